"""The batched closed loop: many lanes (plant x controller x initial depth) through one run at once.

`run_lanes` is `host.sim.simulate` over a lane axis: the same warm-up, the same sensor
sampling (t_sensor, sensor_dt, the reset at the end of the warm-up), the same set-point
schedule, the plant stepped in C (`plantbatch`) and each controller as a batch
(`batchctl`).  It records, per lane and per control period after the warm-up, the true and
the measured depth and the command: exactly what `simulate` records in z, z_meas and u.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E2_WINDOWS, E3_ERRORS, E4_DURATION_S, E4_SCENARIO, \
    E4_SCHEDULE, E5_DURATION_S, E5_SCHEDULE, WARMUP_S
from host.sim import Schedule, setpoint_at

from .batchctl import batch_controller
from .plantbatch import PlantBatch

E1_DURATION_S = 85.0                 # host.experiments.run_all's E1 and E3 runs
E2_DURATION_S = E2_WINDOWS[-1][1]    # 267 s: the end of window T3


@dataclass(frozen=True)
class Experiment:
    """One experiment of the sweep: starting depths (one run each), set-point schedule, duration, warm-up."""

    name: str
    z0s: tuple[float, ...]
    schedule: Schedule
    duration: float
    warmup: float = WARMUP_S
    scenario: object = None   # host.plant.Scenario in run time (E4), or None
    preview: bool = False     # the schedule known ahead: the preview generator's plan (docs/preview.md)

    @property
    def deepest(self) -> float:
        return max(x[1] for x in self.schedule)

    @property
    def planned(self) -> bool:
        """Run through host.preview (known ahead, or a schedule with ramps): per-lane set-point inputs."""
        return self.preview or any(len(x) > 2 for x in self.schedule)


EXPERIMENTS = {
    "e1": Experiment("e1", (0.5,), E1_SCHEDULE, E1_DURATION_S),
    "e2": Experiment("e2", (0.5,), E2_SCHEDULE, E2_DURATION_S),
    "e3": Experiment("e3", tuple(0.65 + e0 for e0 in E3_ERRORS), E1_SCHEDULE, E1_DURATION_S),
    "e4": Experiment("e4", (0.5,), E4_SCHEDULE, E4_DURATION_S, scenario=E4_SCENARIO),
    "e5": Experiment("e5", (0.5,), E5_SCHEDULE, E5_DURATION_S),
}


def sensor_plan(sensor_rate: float, dt: float, warmup: float, n: int) -> np.ndarray:
    """Which control periods take a new sensor reading, as `simulate` decides (index k + nw for k >= -nw).

    The reading taken when the loop starts (before the first period) comes on top of these.
    """
    nw = int(round(warmup / dt))
    take = np.zeros(nw + n, dtype=bool)
    t_sensor, sensor_dt = 0.0, 1.0 / sensor_rate
    for k in range(-nw, n):
        t = k * dt
        if k < 0:
            if t + warmup + 1e-9 >= t_sensor:
                take[k + nw] = True
                t_sensor += sensor_dt
            continue
        if k == 0 and nw:
            t_sensor = 0.0
        if t + 1e-9 >= t_sensor:
            take[k + nw] = True
            t_sensor += sensor_dt * max(1, int((t - t_sensor) / sensor_dt + 1e-9) + 1)
    return take


def draws_needed(plants, dt: float, experiments) -> int:
    """How many sensor noise draws the longest run of `experiments` takes for any of `plants`."""
    need = 0
    for rate in sorted({p.sensor_rate for p in plants}):
        for ex in experiments:
            n = int(round(ex.duration / dt))
            need = max(need, 1 + int(sensor_plan(rate, dt, ex.warmup, n).sum()))
    return need


@dataclass
class LaneRecord:
    """What run_lanes returns: arrays (lanes, periods) after the warm-up, and the shared time base."""

    t: np.ndarray
    z_d: np.ndarray
    z: np.ndarray
    z_meas: np.ndarray
    u: np.ndarray
    neutral: np.ndarray   # per lane, µs

    def run(self, lane: int) -> SimpleNamespace:
        """Lane `lane` as a host.sim.Run look-alike (the fields host.metrics reads)."""
        u = self.u[lane]
        return SimpleNamespace(t=self.t, z=self.z[lane], z_meas=self.z_meas[lane], z_d=self.z_d, u=u,
                               pwm=self.neutral[lane] + u)


def run_lanes(profile_dt: float, plants, noise, lane_noise, z0, groups, ex: Experiment, feed=None) -> LaneRecord:
    """Run experiment `ex` on every lane.

    plants[lane] (PlantParams), z0[lane] (m), noise (plants, draws) with lane_noise[lane] its row;
    groups: list of (controller object, lane slice), the slices covering the lanes in order.
    feed: (z_d, commands) for a planned experiment (host.preview): the raw set-point (periods) that is
    recorded and each lane's set-point input (lanes, periods); None: the schedule, as `simulate`.
    """
    dt = profile_dt
    n = int(round(ex.duration / dt))
    nw = int(round(ex.warmup / dt))
    lanes = len(plants)
    z0 = np.asarray(z0, dtype=float)
    pb = PlantBatch(plants, z0, noise, lane_noise,
                    None if ex.scenario is None else ex.scenario.shifted(ex.warmup))
    batches = [(batch_controller(ctl, sl.stop - sl.start), sl) for ctl, sl in groups]
    rates = sorted({p.sensor_rate for p in plants})
    plans = {r: sensor_plan(r, dt, ex.warmup, n) for r in rates}
    lane_rate = np.array([rates.index(p.sensor_rate) for p in plants])
    plan_m = np.array([plans[r] for r in rates])
    single = len(rates) == 1
    rec_z, rec_zm, rec_u = np.empty((lanes, n)), np.empty((lanes, n)), np.empty((lanes, n))
    zd_rec = np.empty(n)
    t_rec = np.empty(n)
    z_meas = pb.measure()
    u = np.empty(lanes)
    for k in range(-nw, n):
        j = k + nw
        if single:
            if plan_m[0, j]:
                z_meas = pb.measure()
        else:
            mask = plan_m[lane_rate, j]
            if mask.any():
                z_meas = z_meas.copy()
                z_meas[mask] = pb.measure(mask)
        if k < 0:
            z_d = z0
        else:
            t = k * dt
            if feed is None:
                zd = setpoint_at(ex.schedule, t)
                z_d = np.full(lanes, zd)
            else:
                zd, z_d = feed[0][k], feed[1][:, k]
            t_rec[k], zd_rec[k] = t, zd
            rec_z[:, k] = pb.z
            rec_zm[:, k] = z_meas
        for b, sl in batches:
            u[sl] = b.step(z_meas[sl], z_d[sl])
        if k >= 0:
            rec_u[:, k] = u
        pb.advance(u, dt)
    neutral = np.empty(lanes)
    for b, sl in batches:
        neutral[sl] = b.neutral if b.neutral is not None else 0.0
    return LaneRecord(t_rec, zd_rec, rec_z, rec_zm, rec_u, neutral)
