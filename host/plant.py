"""Heave plant of the seed paper, eqs. (5)-(9), (16)-(17), for the simulated vehicle.

(m + m_a) w' = T(v) - d_l w - d_q w |w| - B + d(t),   z' = w      (z, w down positive)
v' = (u - v) / tau                                                 (thruster lag, eq. 6)
T(v) = g_r(t) (v - u_r) for v > u_r, g_l(t) (v - u_l) for v < u_l, else 0   (eq. 9)
u = sat(u_c) to [u_cl, u_cr]                                       (eq. 17)

B is the net buoyancy (upward positive), d(t) a slowly varying bounded disturbance, and
g_l, g_r slopes that vary slowly in time (Assumption 2).  The vehicle floats at the
surface: z >= 0.  Integration: fixed-step RK4, ``substeps`` per control period,
zero-order hold on the command.  The MS5837 model quantises depth to the sensor's
resolution after adding Gaussian noise.  Same seed, same run, bit for bit.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path

from codegen.profile import ProfileError, check_schema, read_toml, resolve
from codegen.resources import host_dir

PLANT_DIR = host_dir() / "plants"

PLANT_SCHEMA = {
    "name": "str",
    "vehicle": {
        "mass_kg": "pos",
        "added_mass_kg": "nonneg",
        "net_buoyancy_n": "num",
        "linear_damping_n_s_per_m": "nonneg",
        "quadratic_damping_n_s2_per_m2": "nonneg",
    },
    "thruster": {
        "time_constant_s": "pos",
        "deadzone_us": "pair",
        "saturation_us": "pair",
        "gain_n_per_us": "list_pos",
        "gain_variation": "nonneg",
        "gain_variation_period_s": "pos",
    },
    "sensor": {"rate_hz": "pos", "noise_m": "nonneg", "resolution_m": "nonneg"},
    "environment": {"disturbance_n": "nonneg", "disturbance_period_s": "pos", "seed": "nonneg"},
    "integration": {"substeps": "pos_int"},
}


@dataclass(frozen=True)
class PlantParams:
    """Validated plant parameters (SI; PWM increments in µs)."""

    name: str
    mass: float
    added_mass: float
    buoyancy: float
    d_lin: float
    d_quad: float
    tau: float
    u_l: float
    u_r: float
    u_cl: float
    u_cr: float
    g_l: float
    g_r: float
    gain_var: float
    gain_period: float
    sensor_rate: float
    noise: float
    resolution: float
    dist: float
    dist_period: float
    seed: int
    substeps: int
    raw: dict

    def hover_command_us(self) -> float:
        """Steady command that balances the net buoyancy at nominal slopes (µs)."""
        if self.buoyancy >= 0:
            return self.u_r + self.buoyancy / self.g_r
        return self.u_l + self.buoyancy / self.g_l

    def with_changes(self, **sections: dict) -> "PlantParams":
        data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.raw.items()}
        for sec, vals in sections.items():
            if isinstance(vals, dict):
                data[sec].update(vals)
            else:
                data[sec] = vals
        return plant_from_dict(data, src=f"{self.name} (modified)")


def plant_from_dict(data: dict, src: str = "plant") -> PlantParams:
    """Validate a parsed plant file; raise ProfileError naming the key on the first problem."""
    try:
        check_schema(data, PLANT_SCHEMA, src)
    except ProfileError as exc:      # the schema check's hint names a profile; a plant file's model is this one
        raise ProfileError(str(exc).replace("codegen/profiles/paper.toml", "host/plants/paper_vehicle.toml")) from None
    th = data["thruster"]
    if len(th["gain_n_per_us"]) != 2:
        raise ProfileError(f"{src}: [thruster] gain_n_per_us must be [reverse, forward]")
    u_l, u_r = th["deadzone_us"]
    u_cl, u_cr = th["saturation_us"]
    if not (u_cl < u_l < 0.0 < u_r < u_cr):
        raise ProfileError(f"{src}: [thruster] deadzone_us must lie strictly inside saturation_us around 0")
    if th["gain_variation"] >= 1.0:
        raise ProfileError(f"{src}: [thruster] gain_variation must be < 1 (slopes stay positive)")
    v, s, e = data["vehicle"], data["sensor"], data["environment"]
    if not isinstance(e["seed"], int):
        raise ProfileError(f"{src}: [environment] seed must be an integer")
    return PlantParams(
        name=data["name"], mass=float(v["mass_kg"]), added_mass=float(v["added_mass_kg"]),
        buoyancy=float(v["net_buoyancy_n"]), d_lin=float(v["linear_damping_n_s_per_m"]),
        d_quad=float(v["quadratic_damping_n_s2_per_m2"]), tau=float(th["time_constant_s"]),
        u_l=float(u_l), u_r=float(u_r), u_cl=float(u_cl), u_cr=float(u_cr),
        g_l=float(th["gain_n_per_us"][0]), g_r=float(th["gain_n_per_us"][1]),
        gain_var=float(th["gain_variation"]), gain_period=float(th["gain_variation_period_s"]),
        sensor_rate=float(s["rate_hz"]), noise=float(s["noise_m"]), resolution=float(s["resolution_m"]),
        dist=float(e["disturbance_n"]), dist_period=float(e["disturbance_period_s"]), seed=int(e["seed"]),
        substeps=int(data["integration"]["substeps"]), raw=data,
    )


def load_plant(path_or_name: str | Path = "paper_vehicle") -> PlantParams:
    """Load and validate a plant file by path or bundled name."""
    path = resolve(path_or_name, PLANT_DIR, "plant")
    return plant_from_dict(read_toml(path, "plant"), src=path.name)


def deadzone_thrust(v: float, u_l: float, u_r: float, g_l: float, g_r: float) -> float:
    """Eq. (9): thrust (N, down positive) of the dead-zone with slopes g_l, g_r outside (u_l, u_r)."""
    if v > u_r:
        return g_r * (v - u_r)
    if v < u_l:
        return g_l * (v - u_l)
    return 0.0


class Plant:
    """The simulated vehicle in heave.  State: depth z (m), velocity w (m/s), thruster state v (µs)."""

    def __init__(self, params: PlantParams, z0: float = 0.5, seed: int | None = None):
        self.p = params
        self.z = max(0.0, float(z0))
        self.w = 0.0
        self.t = 0.0
        rng = random.Random(params.seed if seed is None else seed)
        self._phase_d = rng.uniform(0.0, 2.0 * math.pi)
        self._phase_l = rng.uniform(0.0, 2.0 * math.pi)
        self._phase_r = rng.uniform(0.0, 2.0 * math.pi)
        self._noise = random.Random(rng.getrandbits(64))
        self.v = 0.0  # thruster state (µs): the ESC starts at neutral

    # slowly varying quantities ------------------------------------------------
    def slopes(self, t: float) -> tuple[float, float]:
        """Dead-zone slopes (g_l, g_r) at time t, N/µs (Assumption 2: slow, bounded)."""
        p = self.p
        wv = 2.0 * math.pi / p.gain_period
        return (p.g_l * (1.0 + p.gain_var * math.sin(wv * t + self._phase_l)),
                p.g_r * (1.0 + p.gain_var * math.sin(wv * t + self._phase_r)))

    def disturbance(self, t: float) -> float:
        """Bounded disturbance force (N, down positive)."""
        p = self.p
        return p.dist * math.sin(2.0 * math.pi * t / p.dist_period + self._phase_d)

    def thrust(self, v: float, t: float) -> float:
        g_l, g_r = self.slopes(t)
        return deadzone_thrust(v, self.p.u_l, self.p.u_r, g_l, g_r)

    def _deriv(self, t: float, z: float, w: float, v: float, u: float) -> tuple[float, float, float]:
        p = self.p
        f = self.thrust(v, t) - p.d_lin * w - p.d_quad * w * abs(w) - p.buoyancy + self.disturbance(t)
        if z <= 0.0 and f < 0.0 and w <= 0.0:  # resting at the surface
            return 0.0, 0.0, (u - v) / p.tau
        return w, f / (p.mass + p.added_mass), (u - v) / p.tau

    def advance(self, u_cmd: float, duration: float) -> None:
        """Hold command u_cmd (µs, saturated to [u_cl, u_cr]) for `duration` seconds."""
        p = self.p
        u = min(max(u_cmd, p.u_cl), p.u_cr)
        n = p.substeps
        h = duration / n
        z, w, v, t = self.z, self.w, self.v, self.t
        for _ in range(n):
            k1 = self._deriv(t, z, w, v, u)
            k2 = self._deriv(t + h / 2, z + h / 2 * k1[0], w + h / 2 * k1[1], v + h / 2 * k1[2], u)
            k3 = self._deriv(t + h / 2, z + h / 2 * k2[0], w + h / 2 * k2[1], v + h / 2 * k2[2], u)
            k4 = self._deriv(t + h, z + h * k3[0], w + h * k3[1], v + h * k3[2], u)
            z += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            w += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            v += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            t += h
            if z < 0.0:  # the surface: cannot rise above z = 0
                z = 0.0
                w = max(w, 0.0)
        self.z, self.w, self.v, self.t = z, w, v, t

    def measure(self) -> float:
        """MS5837 depth reading (m): true depth + Gaussian noise, quantised to the resolution."""
        p = self.p
        z = self.z + (self._noise.gauss(0.0, p.noise) if p.noise > 0 else 0.0)
        if p.resolution > 0:
            z = round(z / p.resolution) * p.resolution
        return z


@dataclass(frozen=True)
class Scenario:
    """A plant that changes under way (experiment E4), times in plant time (s since power-on).

    At t_drop the net buoyancy steps by buoyancy_step_n (a payload dropped: more upward force);
    from t_ramp0 to t_ramp1 the thrust slopes sag linearly by slope_sag (a fraction; a battery)
    and the forward dead-zone edge u_r drifts by edge_drift_us.  A `ScenarioPlant` applies it;
    a `Plant` without one computes exactly what it always did.
    """

    t_drop: float
    buoyancy_step_n: float
    t_ramp0: float
    t_ramp1: float
    slope_sag: float
    edge_drift_us: float

    def shifted(self, dt: float) -> "Scenario":
        """The same scenario dt seconds later (run time -> plant time after a warm-up)."""
        return Scenario(self.t_drop + dt, self.buoyancy_step_n, self.t_ramp0 + dt, self.t_ramp1 + dt,
                        self.slope_sag, self.edge_drift_us)

    def ramp(self, t: float) -> float:
        return min(max((t - self.t_ramp0) / (self.t_ramp1 - self.t_ramp0), 0.0), 1.0)

    def buoyancy(self, b: float, t: float) -> float:
        return b + self.buoyancy_step_n if t >= self.t_drop else b


class ScenarioPlant(Plant):
    """`Plant` under a `Scenario`: buoyancy, slopes and the forward edge as functions of time
    (host/sweep/batch_plant.c repeats these operations in this order)."""

    def __init__(self, params: PlantParams, scenario: Scenario, z0: float = 0.5, seed: int | None = None):
        super().__init__(params, z0=z0, seed=seed)
        self.sc = scenario

    def slopes(self, t: float) -> tuple[float, float]:
        g_l, g_r = super().slopes(t)
        f = 1.0 - self.sc.slope_sag * self.sc.ramp(t)
        return g_l * f, g_r * f

    def thrust(self, v: float, t: float) -> float:
        g_l, g_r = self.slopes(t)
        u_r = self.p.u_r + self.sc.edge_drift_us * self.sc.ramp(t)
        return deadzone_thrust(v, self.p.u_l, u_r, g_l, g_r)

    def _deriv(self, t: float, z: float, w: float, v: float, u: float) -> tuple[float, float, float]:
        p = self.p
        f = self.thrust(v, t) - p.d_lin * w - p.d_quad * w * abs(w) - self.sc.buoyancy(p.buoyancy, t) + self.disturbance(t)
        if z <= 0.0 and f < 0.0 and w <= 0.0:  # resting at the surface
            return 0.0, 0.0, (u - v) / p.tau
        return w, f / (p.mass + p.added_mass), (u - v) / p.tau


def make_plant(params: PlantParams, z0: float = 0.5, scenario: Scenario | None = None) -> Plant:
    """A `Plant`, or a `ScenarioPlant` when a scenario is given."""
    return Plant(params, z0=z0) if scenario is None else ScenarioPlant(params, scenario, z0=z0)
