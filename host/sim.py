"""Closed loop: a controller (Python reference or C build) against the simulated plant."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from codegen.errors import AbcDepthError
from codegen.profile import Profile, ProfileError
from codegen.reference import make_controller

from .plant import Plant, PlantParams, make_plant

Schedule = list[tuple[float, float]]


def parse_setpoint(text: str) -> Schedule:
    """'0.65' or '0:0.5,10:0.65,112:0.85' -> [(t, depth), ...] sorted by time, first at t = 0."""
    text = text.strip()
    try:
        if ":" not in text:
            pairs = [(0.0, float(text))]
        else:
            pairs = []
            for item in text.split(","):
                t, d = item.split(":")
                pairs.append((float(t), float(d)))
    except ValueError:
        raise ProfileError(f"--setpoint {text!r}: give a depth in m or time:depth pairs like 0:0.5,10:0.65") from None
    for t, d in pairs:
        if not (math.isfinite(t) and math.isfinite(d)) or t < 0 or not 0.0 <= d <= 1000.0:
            raise ProfileError(f"--setpoint {text!r}: times must be finite and >= 0 s, depths finite in "
                               "[0, 1000] m")
    pairs.sort()
    if pairs[0][0] > 0.0:
        pairs.insert(0, (0.0, pairs[0][1]))
    return pairs


def parse_gain_change(text: str) -> tuple[float, str, float]:
    """'10:ABC_LAMBDA=0.9' -> (10.0, "ABC_LAMBDA", 0.9): a tunable gain set from run time t on."""
    try:
        t, rest = text.split(":", 1)
        name, value = rest.split("=", 1)
        out = (float(t), name.strip(), float(value))
    except ValueError:
        raise AbcDepthError(f"--set-gain {text!r}: give TIME:PARAM=VALUE, e.g. 10:ABC_LAMBDA=0.9") from None
    if not math.isfinite(out[0]) or out[0] < 0:
        raise AbcDepthError(f"--set-gain {text!r}: the time must be finite and >= 0 s")
    return out


def setpoint_at(schedule: Schedule, t: float) -> float:
    z = schedule[0][1]
    for ts, d in schedule:
        if t + 1e-9 >= ts:
            z = d
    return z


@dataclass
class Run:
    """Time series of one closed-loop run (arrays of equal length, one row per control period)."""

    t: np.ndarray
    z: np.ndarray         # true depth, m
    z_meas: np.ndarray    # sensor reading, m
    z_d: np.ndarray       # commanded set-point, m
    z_ref: np.ndarray     # shaped set-point, m
    u: np.ndarray         # command increment, µs
    pwm: np.ndarray       # µs
    s: np.ndarray
    s_eps: np.ndarray
    theta_norm: np.ndarray
    d_m: np.ndarray
    meta: dict = field(default_factory=dict)

    def columns(self) -> dict[str, np.ndarray]:
        return {
            "time_s": self.t, "depth_m": self.z, "depth_meas_m": self.z_meas, "setpoint_m": self.z_d,
            "setpoint_shaped_m": self.z_ref, "error_m": self.z_meas - self.z_d, "s": self.s,
            "s_eps": self.s_eps, "u_us": self.u, "pwm_us": self.pwm, "theta_norm_us": self.theta_norm,
            "d_m_us": self.d_m,
        }

    def write_csv(self, path) -> None:
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.6g")


def _apply_gain(ctl, param, value: float) -> None:
    """ctl.tunable_set of the gain named `param` (its parameter id) or at index `param`."""
    names = [t.param for t in ctl.tunables]
    idx = param if isinstance(param, int) else names.index(param) if param in names else None
    if idx is None:
        raise AbcDepthError(f"--set-gain {param}: not a tunable gain of this controller ([tunable]); use one of "
                            f"{', '.join(names) or 'none (the profile has no [tunable] for this law)'}")
    if not ctl.tunable_set(idx, value):
        t = ctl.tunables[idx]
        raise AbcDepthError(f"--set-gain {t.param}={value!r} refused: outside its box [{t.lo:g}, {t.hi:g}] "
                            "([tunable]); give a value inside it")


def simulate(profile: Profile, plant: PlantParams, controller: str | object, z0: float,
             schedule: Schedule, duration: float, progress=None, warmup: float = 0.0, scenario=None,
             gain_changes=(), preview=None) -> Run:
    """Run one closed loop for `duration` s; the controller runs at the profile's rate.

    `controller` is a CLI name (abc, abc-woc, pid, ardusub, c) or an object with
    init() and step(state, z_meas, z_d) -> (state, StepOut).  With `warmup` > 0 the loop
    first holds depth z0 for that many seconds from power-on (Theta-hat, D_m-hat and
    integrators from zero), and the recorded run starts after it: time 0 is the end of
    the warm-up, as a tank run starts from a vehicle already holding depth.  `scenario`
    (host.plant.Scenario, times in run time) makes the plant change under way (E4).
    `gain_changes`: (t, param, value) tuples, a tunable gain (its parameter id, "ABC_LAMBDA", or
    index) set to value from the first step at or after run time t (`tunable_set`; a value the
    controller refuses is an error).  `preview` (host.preview.Preview): per control period the raw
    set-point to record (steps and ramps) and the controller's set-point input (the planned reference
    fed through the law's front end when the schedule is known ahead); `schedule` is then unused.
    """
    ctl = make_controller(controller, profile) if isinstance(controller, str) else controller
    pl = Plant(plant, z0=z0) if scenario is None else make_plant(plant, z0, scenario.shifted(warmup))
    dt = profile.dt
    n = int(round(duration / dt))
    rec = {k: np.empty(n) for k in ("t", "z", "zm", "zd", "zr", "u", "pwm", "s", "se", "th", "dm")}
    st = ctl.init()
    pending = sorted(gain_changes, key=lambda c: c[0])
    if pending and not hasattr(ctl, "tunable_set"):
        raise AbcDepthError(f"--set-gain: controller {getattr(ctl, 'name', controller)} has no tunable gains; "
                            "use abc, pid, c, c-f32, fixed, ...")
    t_sensor, z_meas = 0.0, pl.measure()
    sensor_dt = 1.0 / plant.sensor_rate
    nw = int(round(warmup / dt))
    for k in range(-nw, n):
        t = k * dt
        if k < 0:
            if t + warmup + 1e-9 >= t_sensor:
                z_meas = pl.measure()
                t_sensor += sensor_dt
            st, out = ctl.step(st, z_meas, z0)
            pl.advance(out.u, dt)
            continue
        if k == 0 and nw:
            t_sensor = 0.0
        if t + 1e-9 >= t_sensor:
            z_meas = pl.measure()
            t_sensor += sensor_dt * max(1, int((t - t_sensor) / sensor_dt + 1e-9) + 1)
        if preview is None:
            z_d = z_in = setpoint_at(schedule, t)
        else:
            z_d, z_in = float(preview.z_d[k]), float(preview.command[k])
        while pending and pending[0][0] <= t + 1e-9:
            _, param, value = pending.pop(0)
            _apply_gain(ctl, param, value)
        st, out = ctl.step(st, z_meas, z_in)
        rec["t"][k], rec["z"][k], rec["zm"][k], rec["zd"][k], rec["zr"][k] = t, pl.z, z_meas, z_d, out.z_ref
        rec["u"][k], rec["pwm"][k], rec["s"][k], rec["se"][k] = out.u, out.pwm, out.s, out.s_eps
        rec["th"][k], rec["dm"][k] = out.theta_norm, out.d_m
        pl.advance(out.u, dt)
        if progress is not None and k % 200 == 0:
            progress(k / n)
    return Run(rec["t"], rec["z"], rec["zm"], rec["zd"], rec["zr"], rec["u"], rec["pwm"], rec["s"], rec["se"],
               rec["th"], rec["dm"], meta={"controller": getattr(ctl, "name", str(controller)), "z0": z0,
                                            "profile": profile.name, "plant": plant.name, "dt": dt})
