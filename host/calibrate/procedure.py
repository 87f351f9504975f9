"""The calibration procedure played on the simulated vehicle: the firmware's rules, on the Python plant.

`run_procedure(profile, plant)` plays codegen/calibration.py's table at the control rate with
the plant's sensor model, the envelope rules (recovery holds, aborts) and the profile's PID
(codegen/reference.py) as the depth hold, and returns the record (time_s, depth_m, pwm_us per
control period, the same columns the logger writes) with what happened.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from codegen import calibration as cal
from codegen.errors import AbcDepthError
from codegen.law.design import FloatController
from codegen.laws import pid as pid_law
from host.plant import Plant, PlantParams


class CalibrationAbort(AbcDepthError):
    """The procedure stopped early (the firmware's abort); the message says why."""


@dataclass
class Record:
    """What the logger records during a calibration: one row per control period."""

    t: np.ndarray        # s since the procedure started
    depth: np.ndarray    # measured depth, m
    pwm: np.ndarray      # commanded PWM, µs (neutral + u)
    neutral_us: float = 1500.0
    stage: list = field(default_factory=list)      # per row: the segment's purpose or "recovery"
    true_depth: np.ndarray | None = None           # simulation only
    events: list = field(default_factory=list)     # (time_s, text)
    aborted: str | None = None

    @property
    def u(self) -> np.ndarray:
        return self.pwm - self.neutral_us

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def write_csv(self, path) -> None:
        data = np.column_stack([self.t, self.depth, self.pwm])
        np.savetxt(path, data, delimiter=",", header="time_s,depth_m,pwm_us", comments="", fmt=["%.3f", "%.5f", "%.2f"])


@dataclass
class Faults:
    """Injected faults for tests of the abort rules (times in s of procedure time; None: never)."""

    sensor_fault_at: float | None = None    # readings become NaN (the firmware's sensor fault)
    link_lost_at: float | None = None       # the ground station's heartbeats stop
    abort_command_at: float | None = None   # the operator's abort command


class _Progress:
    def __init__(self, stream, total_s: float):
        self.stream, self.total, self.last = stream, total_s, -1e9
        self.tty = stream is not None and getattr(stream, "isatty", lambda: False)()

    def __call__(self, t: float, stage: str, z: float, pwm: float, final: bool = False) -> None:
        """One status line (redrawn in place on a terminal; every 10 s of run time otherwise)."""
        if self.stream is None or (t - self.last < (1.0 if self.tty else 10.0) and not final):
            return
        self.last = t
        self.stream.write(f"{chr(13) if self.tty else ''}calibrate: {stage:<18s} depth {z:5.2f} m  PWM {pwm:6.1f} µs  "
                          f"time left {max(0.0, self.total - t):5.1f} s" + ("" if self.tty and not final else "\n"))
        self.stream.flush()


def run_procedure(profile, plant: PlantParams, z0: float | None = None, seed: int | None = None,
                  faults: Faults | None = None, progress=None) -> Record:
    """Play the calibration on the simulated vehicle; return the record (aborted: Record.aborted says why).

    z0: starting depth (default: the envelope's centre, where the operator brings the vehicle);
    seed: the plant's noise and phase seed (default: the plant file's); progress: a stream for
    the one-line progress display (None: quiet).
    """
    faults = faults or Faults()
    segs = cal.schedule(profile)
    env = cal.envelope(profile)
    c = profile.calibration
    lo_b, hi_b = cal.band(profile)
    dt = profile.dt
    z_c = env["centre_m"]
    pl = Plant(plant, z0=z_c if z0 is None else z0, seed=seed)
    pid = FloatController(profile, "pid")
    st = pid.init()
    hold_integral = 0.0
    sensor_dt = 1.0 / plant.sensor_rate
    t_sensor, z_meas = 0.0, pl.measure()
    rows_t, rows_z, rows_pwm, rows_stage, rows_true = [], [], [], [], []
    events: list = []
    prog = _Progress(progress, min(c["max_duration_s"], cal.duration_s(profile)))
    if not env["trigger_low_m"] <= z_meas <= env["trigger_high_m"]:
        raise CalibrationAbort(f"the vehicle is at {z_meas:.2f} m, outside [{env['trigger_low_m']:g}, "
                               f"{env['trigger_high_m']:g}] m; bring it into the envelope before starting")
    k_seg, t_seg = 0, 0.0          # current segment and time spent in it
    recovering, t_rec = False, 0.0
    was_holding = False
    proc_t = 0.0                   # the table's clock (stands still during a recovery)
    aborted = None
    n_max = int(round(c["max_duration_s"] / dt))
    k = 0
    for k in range(n_max):
        t = k * dt
        if t + 1e-9 >= t_sensor:
            z_meas = pl.measure()
            t_sensor += sensor_dt
            if faults.sensor_fault_at is not None and t >= faults.sensor_fault_at:
                z_meas = math.nan
        # aborts ---------------------------------------------------------------------
        lo_d, hi_d = profile.depth_range_m
        if not (math.isfinite(z_meas) and lo_d - 1.0 <= z_meas <= hi_d + 1.0):
            aborted = f"sensor fault at t = {t:.1f} s (depth reading {z_meas!r})"
        elif faults.link_lost_at is not None and t - faults.link_lost_at >= c["link_timeout_s"]:
            aborted = f"lost link: no ground-station heartbeat for {c['link_timeout_s']:g} s (t = {t:.1f} s)"
        elif faults.abort_command_at is not None and t >= faults.abort_command_at:
            aborted = f"abort command at t = {t:.1f} s"
        elif not env["min_depth_m"] <= z_meas <= env["max_depth_m"]:
            aborted = (f"depth {z_meas:.2f} m left the envelope [{env['min_depth_m']:g}, {env['max_depth_m']:g}] m "
                       f"at t = {t:.1f} s")
        elif recovering and t_rec > c["recovery_timeout_s"]:
            aborted = f"the depth hold did not bring the vehicle back within {c['recovery_timeout_s']:g} s"
        if aborted:
            events.append((t, "abort: " + aborted))
            break
        # envelope: recovery -------------------------------------------------------------
        seg = segs[k_seg]
        if not recovering and not seg.hold and not env["trigger_low_m"] <= z_meas <= env["trigger_high_m"]:
            recovering, t_rec = True, 0.0
            events.append((t, f"recovery from {z_meas:.2f} m (segment {k_seg} interrupted)"))
        if recovering and t_rec > 0 and abs(z_meas - z_c) <= env["recovery_band_m"]:
            recovering, t_seg = False, 0.0    # play the interrupted segment again from its start
            events.append((t, f"recovered after {t_rec:.1f} s"))
        # the command ------------------------------------------------------------------------
        holding = recovering or seg.hold
        if holding and not was_holding:
            st = pid_law.restart_hold(st, z_meas, hold_integral)  # a hold starts from here
        st, out = pid.step(st, z_meas, z_c)
        if holding:
            u = out.u
            hold_integral = pid_law.integral_of(st)
        else:
            u = float(seg.u_us)
            st = pid_law.with_integral(st, hold_integral)
        was_holding = holding
        u = min(max(u, lo_b), hi_b)
        stage = "recovery" if recovering else seg.purpose
        rows_t.append(t)
        rows_z.append(z_meas)
        rows_pwm.append(profile.neutral_us + u)
        rows_stage.append(stage)
        rows_true.append(pl.z)
        prog(t, stage, z_meas, profile.neutral_us + u)
        pl.advance(u, dt)
        # clocks -------------------------------------------------------------------------------
        if recovering:
            t_rec += dt
        else:
            t_seg += dt
            proc_t += dt
            if t_seg >= seg.duration_s - 1e-9:
                k_seg, t_seg = k_seg + 1, 0.0
                if k_seg == len(segs):
                    break
    else:
        events.append((n_max * dt, f"time cap of {c['max_duration_s']:g} s reached at segment {k_seg}"))
    prog(rows_t[-1] if rows_t else 0.0, "aborted" if aborted else "done", z_meas,
         profile.neutral_us, final=True)
    return Record(np.array(rows_t), np.array(rows_z), np.array(rows_pwm), profile.neutral_us, rows_stage,
                  np.array(rows_true), events, aborted)


def default_progress():
    """stderr, where status goes."""
    return sys.stderr
