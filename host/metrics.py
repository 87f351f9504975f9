"""Run metrics as the paper reports them, plus command activity (chattering).

Definitions (docs/model.md, "Metrics"):
- error e = measured depth - commanded set-point (m), sampled at the 2 Hz telemetry rate;
- ia_m: sum of |e| over the 2 Hz samples of the window (the paper's Table 2 IA);
- rmse_m: root mean square of e over the same samples;
- overshoot_m: for a window that starts with a set-point step of size D, the largest
  excursion past the new set-point in the direction of the step, max((z - z_d) sign(D));
  negative when the depth never reaches the set-point;
- rise_time_s: time from 10 % to 90 % of the step (true depth, control-rate samples);
- energy_us_s: integral of |u| dt (µs s), the thruster effort;
- sign_changes_per_s: reversals of the thrust direction, sign(u) changes per second;
- du_rms_us: RMS of the step-to-step command change, the chattering amplitude;
- pwm_min_us / pwm_max_us: the command's range.
"""
from __future__ import annotations

import math

import numpy as np

TELEMETRY_HZ = 2.0


def telemetry_indices(t: np.ndarray, t0: float, t1: float, rate_hz: float = TELEMETRY_HZ) -> np.ndarray:
    """Indices of the control-rate samples nearest to the 2 Hz telemetry instants in [t0, t1]."""
    dt = t[1] - t[0]
    times = np.arange(math.ceil(t0 * rate_hz - 1e-9), math.floor(t1 * rate_hz + 1e-9) + 1) / rate_hz
    idx = np.rint((times - t[0]) / dt).astype(int)
    return idx[(idx >= 0) & (idx < len(t))]


def window_metrics(run, t0: float, t1: float, step_from: float | None = None) -> dict:
    """Metrics of `run` over [t0, t1] s.  `step_from`: depth before the window's step, if any."""
    t = run.t
    sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    idx = telemetry_indices(t, t0, t1)
    e = run.z_meas[idx] - run.z_d[idx]
    u = run.u[sel]
    dt = t[1] - t[0]
    sgn = np.sign(u)
    sgn = sgn[sgn != 0]
    dur = max(t1 - t0, dt)
    m = {
        "ia_m": float(np.sum(np.abs(e))),
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "energy_us_s": float(np.sum(np.abs(u)) * dt),
        "sign_changes_per_s": float(np.count_nonzero(np.diff(sgn)) / dur),
        "du_rms_us": float(np.sqrt(np.mean(np.diff(u) ** 2))) if len(u) > 1 else 0.0,
        "pwm_min_us": float(run.pwm[sel].min()),
        "pwm_max_us": float(run.pwm[sel].max()),
        "overshoot_m": None,
        "rise_time_s": None,
    }
    target = float(run.z_d[sel][0])
    if step_from is not None and abs(target - step_from) > 1e-9:
        d = target - step_from
        z = run.z[sel]
        m["overshoot_m"] = float(np.max((z - target) * np.sign(d)))
        frac = (z - step_from) / d
        i10 = np.argmax(frac >= 0.1) if np.any(frac >= 0.1) else None
        i90 = np.argmax(frac >= 0.9) if np.any(frac >= 0.9) else None
        if i10 is not None and i90 is not None and i90 >= i10:
            m["rise_time_s"] = float((i90 - i10) * dt)
    return m


def last_max_abs_error(run, seconds: float = 20.0) -> float:
    """max |measured depth - set-point| over the last `seconds` of the run (m)."""
    sel = run.t >= run.t[-1] - seconds + 1e-9
    return float(np.max(np.abs(run.z_meas[sel] - run.z_d[sel])))


def in_deadzone_count(run, u_l: float, u_r: float) -> int:
    """How many commands lie strictly inside the dead-zone (u_l, u_r)."""
    return int(np.count_nonzero((run.u > u_l) & (run.u < u_r)))
