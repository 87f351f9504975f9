"""`abcdepth plot FILE.csv --out FILE.png`: a telemetry CSV (written by the logger) as one figure."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .errors import TelemetryError  # noqa: E402
from .writers import whole_lines  # noqa: E402

NEEDED = ("time_s", "depth_m", "setpoint_m", "error_m", "pwm_us", "mode", "s", "s_eps", "theta_norm_us", "d_m_us")


def _float(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.nan


def read_log_csv(path: Path) -> dict[str, np.ndarray]:
    """The columns of a telemetry CSV as float arrays (empty cells -> NaN); complete lines only."""
    path = Path(path)
    if not path.is_file():
        raise TelemetryError(f"{path}: no such file; give a CSV written by abcdepth log --out")
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        text = fh.read()
    lines = whole_lines(text).splitlines(keepends=True)     # a SIGKILLed logger may leave its last line cut
    rows = list(csv.reader(lines))
    if not rows:
        raise TelemetryError(f"{path}: empty; give a CSV written by abcdepth log --out")
    header = rows[0]
    missing = [c for c in NEEDED if c not in header]
    if missing:
        raise TelemetryError(f"{path}: not a telemetry CSV (no column {', '.join(missing)}); "
                             "give a CSV written by abcdepth log --out")
    body = [r for r in rows[1:] if len(r) == len(header)]
    if not body:
        raise TelemetryError(f"{path}: no data rows to plot; log for longer (abcdepth log --duration S)")
    cols = list(zip(*body))
    return {name: np.array([_float(v) for v in cols[i]]) for i, name in enumerate(header)}


def _time_axis(d: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
    t = d["time_s"]
    if len(t) > 1 and np.any(np.diff(t) < 0) and "host_time_s" in d and np.all(np.isfinite(d["host_time_s"])):
        return d["host_time_s"] - d["host_time_s"][0], "host time s (the vehicle restarted during the log)"
    return t, "vehicle time since boot s"


def _shade_faults(ax, t: np.ndarray, mode: np.ndarray) -> None:
    fault = mode == 2
    if not fault.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, fault.astype(int), 0]))
    for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:red", alpha=0.12, lw=0,
                   label="fault" if k == 0 else None)


def plot_log(csv_path: Path, out: Path, deadzone=(1460.0, 1507.0), saturation=(1434.5, 1532.5),
             title: str | None = None) -> int:
    """Write the figure; returns the number of rows plotted. The PNG appears only when complete."""
    out = Path(out)
    if out.is_dir() or not out.parent.is_dir():
        raise TelemetryError(f"--out {out}: give a file name in an existing directory")
    d = read_log_csv(Path(csv_path))
    t, xlabel = _time_axis(d)
    mode = d["mode"]
    fig, axs = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    ax = axs[0]
    ax.plot(t, d["depth_m"], lw=1.0, label="depth")
    ax.step(t, d["setpoint_m"], where="post", color="k", ls=":", lw=1.0, label="set-point")
    ax.invert_yaxis()
    ax.set_ylabel("depth m (down)")
    ax = axs[1]
    ax.plot(t, d["error_m"] * 100, lw=0.8, label="depth - set-point")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_ylabel("error cm")
    ax = axs[2]
    ax.plot(t, d["pwm_us"], lw=0.7, label="PWM (ABCSTATE)")
    if "servo1_raw_us" in d and np.isfinite(d["servo1_raw_us"]).any():
        ax.plot(t, d["servo1_raw_us"], lw=0.5, ls="--", alpha=0.7, label="servo1 (SERVO_OUTPUT_RAW)")
    ax.axhspan(deadzone[0], deadzone[1], color="tab:orange", alpha=0.15, lw=0,
               label=f"dead-zone {deadzone[0]:g}..{deadzone[1]:g}")
    for k, v in enumerate(saturation):
        ax.axhline(v, color="tab:red", ls="--", lw=0.8, label="saturation" if k == 0 else None)
    ax.set_ylabel("PWM µs")
    ax = axs[3]
    ax.plot(t, d["s"], lw=0.8, label="s")
    ax.plot(t, d["s_eps"], lw=0.8, ls="--", label="s_eps")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_ylabel("sliding variable")
    ax = axs[4]
    ax.plot(t, d["theta_norm_us"], lw=0.8, label="||Theta-hat|| µs")
    ax.plot(t, d["d_m_us"], lw=0.8, label="D_m-hat µs")
    ax.set_ylabel("adaptive µs")
    ax.set_xlabel(xlabel)
    for ax in axs:
        _shade_faults(ax, t, mode)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    fig.suptitle(title if title is not None else Path(csv_path).name)
    fig.tight_layout()
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.part.png")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return len(t)
