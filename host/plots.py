"""Figures: depth and set-point, error, thruster command with the dead-zone and saturation bands."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _bands(ax, profile) -> None:
    n = profile.neutral_us
    ax.axhspan(n + profile.u_l, n + profile.u_r, color="tab:orange", alpha=0.15, lw=0, label="dead-zone")
    for v in (profile.u_cl, profile.u_cr):
        ax.axhline(n + v, color="tab:red", ls="--", lw=0.8)
    ax.axhline(n + profile.u_cl, color="tab:red", ls="--", lw=0.8, label="saturation")


def plot_experiment(runs: dict, profile, path: Path, title: str = "") -> None:
    """One figure per experiment: depth, error and PWM of each run against time."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, (label, r) in enumerate(runs.items()):
        col = f"C{i}"
        axs[0].plot(r.t, r.z, color=col, lw=1.0, label=label)
        axs[1].plot(r.t, (r.z_meas - r.z_d) * 100, color=col, lw=0.8, label=label)
        axs[2].plot(r.t, r.pwm, color=col, lw=0.5, alpha=0.8, label=label)
    first = next(iter(runs.values()))
    axs[0].step(first.t, first.z_d, where="post", color="k", ls=":", lw=1.0, label="set-point")
    axs[0].invert_yaxis()
    axs[0].set_ylabel("depth m (down)")
    axs[1].set_ylabel("error cm")
    axs[1].axhline(4, color="grey", lw=0.5)
    axs[1].axhline(-4, color="grey", lw=0.5)
    _bands(axs[2], profile)
    axs[2].set_ylabel("PWM µs")
    axs[2].set_xlabel("time s")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(run, profile, path: Path) -> None:
    """A single run: depth, error, PWM, and the adaptive states."""
    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    axs[0].plot(run.t, run.z, lw=1.0, label="depth")
    axs[0].plot(run.t, run.z_ref, lw=0.8, ls="--", label="shaped set-point")
    axs[0].step(run.t, run.z_d, where="post", color="k", ls=":", label="set-point")
    axs[0].invert_yaxis()
    axs[0].set_ylabel("depth m")
    axs[1].plot(run.t, (run.z_meas - run.z_d) * 100, lw=0.8, label="measured depth - set-point")
    axs[1].set_ylabel("error cm")
    axs[2].plot(run.t, run.pwm, lw=0.5)
    _bands(axs[2], profile)
    axs[2].set_ylabel("PWM µs")
    axs[3].plot(run.t, run.theta_norm, label="||Theta-hat|| (or |integrator|) µs")
    axs[3].plot(run.t, run.d_m, label="D_m-hat µs")
    axs[3].set_xlabel("time s")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
