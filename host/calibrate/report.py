"""The calibration's output directory: plant.toml, profile.toml, record.csv, report.md and its figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from codegen import calibration as cal
from host.sweep.dist import _toml_value, plant_toml

from .api import Result


def profile_toml(data: dict, comment: str) -> str:
    """A profile's text: top-level keys, then each table (values written so they read back exactly)."""
    out = [f"# {comment}"]
    out += [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for sec, vals in data.items():
        if isinstance(vals, dict):
            out += ["", f"[{sec}]"] + [f"{k} = {_toml_value(v)}" for k, v in vals.items()]
    return "\n".join(out) + "\n"


def distribution_toml(data: dict, comment: str) -> str:
    """A distribution file's text (docs/sweep.md): numbers, pairs, and inline {normal = [m, sd]} tables."""
    def val(v):
        if isinstance(v, dict):
            (k, a), = v.items()
            return f"{{{k} = {_toml_value(a)}}}"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return _toml_value(v)

    out = [f"# {comment}", f"name = {_toml_value(data['name'])}"]
    for sec, vals in data.items():
        if isinstance(vals, dict):
            out += ["", f"[{sec}]"] + [f"{k} = {val(v)}" for k, v in vals.items()]
    return "\n".join(out) + "\n"


def write_outputs(out: Path, res: Result, source: str) -> dict[str, Path]:
    """Write every output file into `out`; return their paths by role.  All of them are made in a
    temporary directory beside `out` first, then moved in: a failure leaves no half-written set."""
    import os
    import shutil

    names = {"plant": "plant.toml", "profile": "profile.toml", "dist": "plant_dist.toml", "record": "record.csv",
             "report": "report.md", "fit_png": "fit.png", "record_png": "record.png"}
    out = Path(out)
    tmp = out.parent / f".{out.name}.{os.getpid()}.part"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        paths = {k: tmp / v for k, v in names.items()}
        paths["plant"].write_text(plant_toml(res.plant_dict, f"calibrated from {source} (abcdepth calibrate)"))
        paths["profile"].write_text(profile_toml(res.profile.raw, f"{res.profile.source}: deadzone_us from "
                                                 f"abcdepth calibrate ({source})"))
        paths["dist"].write_text(distribution_toml(res.dist_dict, f"the uncertainty of the fit of {source}: each fitted "
                                                   "value's jackknife standard deviation (abcdepth calibrate); "
                                                   "abcdepth sweep --plants this file"))
        res.record.write_csv(paths["record"])
        _plots(res, paths)
        paths["report"].write_text(report_md(res, source))
        if not out.exists():
            os.replace(tmp, out)
        else:
            for v in names.values():
                os.replace(tmp / v, out / v)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {k: out / v for k, v in names.items()}


def _plots(res: Result, paths) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = res.fit.series
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    ax[0].plot(s["t"], s["force_n"], lw=0.8, label="M a (smoothed depth)")
    ax[0].plot(s["t"], s["model_n"], lw=0.8, label="fitted model")
    ax[0].set_ylabel("force, N")
    ax[0].legend(loc="upper right")
    ax[1].plot(s["t"], s["residual_n"], lw=0.6, color="k")
    ax[1].set_ylabel("residual, N")
    ax[2].plot(s["t"], s["disturbance_n"], lw=0.8, color="tab:red")
    ax[2].set_ylabel("fitted disturbance, N")
    ax[2].set_xlabel("time, s")
    fig.suptitle("heave equation: data against the fit")
    fig.tight_layout()
    fig.savefig(paths["fit_png"], dpi=90)
    plt.close(fig)
    r = res.record
    env = cal.envelope(res.profile)
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax[0].plot(r.t, r.depth, lw=0.8, label="measured depth")
    for k in ("min_depth_m", "max_depth_m"):
        ax[0].axhline(env[k], color="r", lw=0.8)
    for k in ("trigger_low_m", "trigger_high_m"):
        ax[0].axhline(env[k], color="orange", lw=0.8, ls="--")
    ax[0].invert_yaxis()
    ax[0].set_ylabel("depth, m (down)")
    ax[1].step(r.t, r.pwm, where="post", lw=0.8)
    ax[1].set_ylabel("PWM, µs")
    ax[1].set_xlabel("time, s")
    fig.suptitle("the calibration run: envelope (red), recovery triggers (orange)")
    fig.tight_layout()
    fig.savefig(paths["record_png"], dpi=90)
    plt.close(fig)


def report_md(res: Result, source: str) -> str:
    f, sd, ci = res.fit, res.fit.std, res.fit.ci
    env = cal.envelope(res.profile)
    c = res.profile.calibration
    inside = res.stopping_m <= c["margin_m"]
    rows = [("dead-zone edge u_l", "u_l", "µs"), ("dead-zone edge u_r", "u_r", "µs"),
            ("reverse slope g_l", "g_l", "N/µs"), ("forward slope g_r", "g_r", "N/µs"),
            ("net buoyancy B (up +)", "B", "N"), ("linear damping d_l", "d_l", "N s/m"),
            ("quadratic damping d_q", "d_q", "N s²/m²"), ("thruster lag tau", "tau", "s")]
    L = [f"# Calibration: {source}", "",
         f"Record: {f.duration_s:.1f} s, {f.n_rows} rows in the fit; {res.recoveries} recoveries. "
         f"Mass + added mass {f.mass_total:g} kg, assumed known ({res.mass_source}): depth and PWM alone cannot "
         "give it (scaling every force and the mass together leaves the motion unchanged), so every force "
         "parameter scales with it; the dead-zone edges and tau do not.", "",
         "| parameter | fitted | 95 % interval | std dev | unit |", "|---|---|---|---|---|"]
    for label, n, unit in rows:
        val = f.tau if n == "tau" else f.value(n)
        if n == "tau" and not f.tau_identified:
            L.append(f"| {label} | {val:.4g} (kept) | not identified | | {unit} |")
            continue
        lo, hi = ci.get(n, (float("nan"), float("nan")))
        L.append(f"| {label} | {val:.4g} | [{lo:.4g}, {hi:.4g}] | {sd[n]:.2g} | {unit} |")
    L += ["", f"Intervals: {f.as_json()['ci95']['method']} (docs/calibration.md, \"Confidence intervals\"). "
          "The slopes are their means over the run (the fit models their slow variation).  The mass's own "
          "uncertainty is not in them: the force parameters scale with it."]
    if not f.tau_identified:
        L += ["", f"The record does not pin tau down; the plant file's value {f.tau:g} s is kept."]
    dist = f.disturbance
    per = (f"a periodic part of {dist['amplitude_n']:.2f} N amplitude, period {dist['period_s']:.1f} s"
           if dist.get("period_s") else "no periodic part")
    L += ["", f"RMS residual of the heave equation: {f.rms_residual_n:.3f} N. Fitted disturbance: {per}, and a slow "
          f"bias peaking at {dist.get('bias_peak_n', 0.0):.2f} N (together at most {f.series['dist_peak_n']:.2f} N).", "",
          "## Safety", "",
          f"Envelope [{env['min_depth_m']:g}, {env['max_depth_m']:g}] m; recoveries start at "
          f"{env['trigger_low_m']:g} m and {env['trigger_high_m']:g} m (margin {c['margin_m']:g} m).",
          f"Stopping distance past a trigger line, from the fitted dynamics: **{res.stopping_m:.2f} m** "
          "(the worst direction: arriving at the extreme command's terminal speed, with the fitted disturbance's "
          "peak pushing outwards, braked by the depth hold; x 1.25 + 2 cm). "
          + ("It is inside the margin: the procedure keeps this vehicle inside the envelope."
             if inside else f"It exceeds the margin: widen margin_m to at least {res.stopping_m:.2f} m, or the "
             "depth may leave the envelope (the procedure then aborts)."), ""]
    if np.isfinite(res.excursion_m):
        L += [f"This run's largest excursion past a trigger line: {res.excursion_m:.2f} m.", ""]
    L += ["## Outputs", "", "- `plant.toml`: the plant file with the fitted values (mass, sensor and environment kept)",
          "- `plant_dist.toml`: the fit's uncertainty as a distribution file (each fitted value normal with its "
          "standard deviation): `abcdepth sweep --plants plant_dist.toml`",
          "- `profile.toml`: the profile with the fitted `deadzone_us`"
          + (" (omega1, omega2 scaled down to Remark 7's bound min(u_cr - u_r, u_l - u_cl))" if res.omega_scaled else ""),
          "- `record.csv`: time_s, depth_m, pwm_us", "", "## Figures", "",
          "![fit](fit.png)", "", "![record](record.png)", ""]
    ev = [f"- t = {t:.1f} s: {e}" for t, e in res.record.events]
    if ev:
        L += ["## Events", ""] + ev + [""]
    return "\n".join(L)
