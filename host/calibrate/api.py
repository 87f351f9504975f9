"""The calibration as library calls: run (simulated) or read a record, fit, and turn the fit into files.

calibrate_plant(profile, plant)   the procedure on the simulated vehicle, then the fit
calibrate_log(path, profile, base) the fit of a recorded run (time_s, depth_m, pwm_us)
fitted_plant_dict / fitted_profile_dict   the plant file and the profile the fit gives
stopping_distance(profile, fit)   how far past a recovery trigger line the vehicle can go
"""
from __future__ import annotations

import copy
import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen import calibration as cal
from codegen.profile import Profile, ProfileError, profile_from_dict
from codegen.law.design import FloatController
from codegen.laws import pid as pid_law
from host.plant import Plant, PlantParams, plant_from_dict

from .fit import Fit, NotIdentifiable, fit_record
from .procedure import CalibrationAbort, Faults, Record, run_procedure

STOP_FACTOR, STOP_ALLOWANCE_M = 1.25, 0.02   # the stated stopping distance: simulated x 1.25 + 2 cm


@dataclass
class Result:
    record: Record
    fit: Fit
    profile: Profile            # the profile with the fitted dead-zone
    plant_dict: dict            # the fitted plant file's data
    dist_dict: dict             # the fit's uncertainty as a distribution file's data
    stopping_m: float           # stated stopping distance past a trigger line (from the fitted dynamics)
    excursion_m: float          # the largest excursion past a trigger line in this run (nan for a log)
    recoveries: int
    mass_source: str
    omega_scaled: bool = False  # the profile's omega1, omega2 were scaled down to Remark 7's bound


def mass_total(plant: PlantParams) -> float:
    return plant.mass + plant.added_mass


def load_base_plant(path_or_name, flag: str = "--plant") -> PlantParams:
    """The plant file the calibration takes the mass from: refused in one line, naming the key, when it has
    no [vehicle] mass_kg or added_mass_kg (the fit cannot give them: docs/calibration.md, "What it assumes")."""
    from codegen.profile import read_toml, resolve
    from host.plant import PLANT_DIR, load_plant

    path = resolve(path_or_name, PLANT_DIR, "plant")
    data = read_toml(path, "plant")
    veh = data.get("vehicle") if isinstance(data.get("vehicle"), dict) else {}
    for key, what in (("mass_kg", "the vehicle's mass, weighed in air"),
                      ("added_mass_kg", "its added mass in heave (estimated: docs/calibration.md, What it assumes)")):
        if key not in veh:
            raise ProfileError(f"{flag} {path.name}: no [vehicle] {key}; the fit needs {what} to turn accelerations into "
                               f"forces; add {key} to the plant file (host/plants/paper_vehicle.toml shows the format)")
    return load_plant(path)


def _fit(record: Record, profile: Profile, base: PlantParams) -> Fit:
    return fit_record(record.t, record.depth, record.u, mass_total(base), cal.band(profile),
                      prior=(profile.u_l, profile.u_r), tau_prior=base.tau)


def calibrate_plant(profile: Profile, plant: PlantParams, seed: int | None = None, progress=None,
                    faults: Faults | None = None) -> Result:
    """Run the procedure on the simulated `plant` and fit; CalibrationAbort / NotIdentifiable on failure."""
    rec = run_procedure(profile, plant, seed=seed, faults=faults, progress=progress)
    if rec.aborted:
        raise CalibrationAbort(f"calibration aborted: {rec.aborted}")
    res = _result(rec, profile, plant, "the plant file's mass_kg + added_mass_kg (simulation: the true values)")
    env = cal.envelope(profile)
    z = rec.true_depth
    res.excursion_m = float(max(0.0, np.max(env["trigger_low_m"] - z), np.max(z - env["trigger_high_m"])))
    return res


def read_log(path) -> Record:
    """A recorded run: the logger's CSV (columns time_s, depth_m, pwm_us; header row; extra columns such as
    `filled` ignored; a last line without its newline, cut by a killed logger, is dropped), or a .tlog of the firmware's calibration (its CALREC frames, `read_tlog`)."""
    if str(path).lower().endswith(".tlog"):
        return read_tlog(path)
    from host.telemetry.writers import whole_lines

    try:
        with open(path, newline="") as f:
            # the logger's guarantee: only the last line can be cut (a SIGKILL mid-write); whole lines only
            rows = list(csv.reader(whole_lines(f.read()).splitlines()))
    except OSError as exc:
        raise ProfileError(f"--from-log {path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ProfileError(f"--from-log {path}: not a text CSV; give the logger's CSV (time_s, depth_m, pwm_us) or a "
                           ".tlog") from None
    if not rows:
        raise ProfileError(f"--from-log {path}: empty file; give the logger's CSV (time_s, depth_m, pwm_us)")
    head = [h.strip() for h in rows[0]]
    missing = [c for c in ("time_s", "depth_m", "pwm_us") if c not in head]
    if missing:
        raise ProfileError(f"--from-log {path}: no column {', '.join(missing)}; the header must name time_s, depth_m, "
                           "pwm_us")
    ix = [head.index(c) for c in ("time_s", "depth_m", "pwm_us")]
    try:
        data = np.array([[float(r[i]) for i in ix] for r in rows[1:] if r], dtype=float)
    except (ValueError, IndexError):
        raise ProfileError(f"--from-log {path}: a row is not three numbers time_s, depth_m, pwm_us") from None
    if data.size == 0 or not np.all(np.isfinite(data)):
        raise ProfileError(f"--from-log {path}: no rows, or a value is not finite")
    return Record(data[:, 0] - data[0, 0], data[:, 1], data[:, 2])


def read_tlog(path, sysid: int = 1) -> Record:
    """The calibration record in a .tlog (MAVProxy's format, `abcdepth log --tlog`): the vehicle's CALREC
    frames decoded as `abcdepth calibrate --port` does (lost frames filled), with its CAL: texts.  A run
    the vehicle aborted is refused as a live one is; one whose last frame is missing too."""
    from host.telemetry.calrec import CalRecord
    from host.telemetry.writers import text_of

    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        raise ProfileError(f"--from-log {path}: no such file, or empty; give a .tlog written by abcdepth log --tlog "
                           "during the calibration")
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(p.resolve()))
    except Exception as exc:  # noqa: BLE001 - mavutil raises anything on a foreign file
        raise ProfileError(f"--from-log {path}: cannot read it as a .tlog ({type(exc).__name__})") from None
    rec, texts = CalRecord(sysid), []
    try:
        while True:
            try:
                msg = conn.recv_msg()
            except Exception:  # noqa: BLE001
                raise ProfileError(f"--from-log {path}: garbled after {rec.frames} calibration frames; is it a "
                                   ".tlog (8-byte timestamp + MAVLink frame records)?") from None
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == sysid:
                tx = text_of(msg.text)
                if tx.startswith("CAL:"):
                    texts.append(tx)
            rec.update(msg)
    finally:
        try:
            conn.close()
        except Exception:  # noqa: BLE001
            pass
    if rec.n == 0:
        raise ProfileError(f"--from-log {path}: no calibration record (DEBUG_FLOAT_ARRAY {cal.RECORD_NAME}) from "
                           f"system {sysid} in it; capture the run with abcdepth log --tlog while it runs")
    abort = next((tx for tx in texts if tx.startswith("CAL: abort") and "time cap" not in tx), None)
    if abort is not None:
        raise CalibrationAbort(f"--from-log {path}: the vehicle aborted this calibration ({abort}); nothing fitted, "
                               "run it again")
    if not rec.ended:
        raise ProfileError(f"--from-log {path}: the record stops at sample {rec.n} without the run's last frame (the "
                           "capture ended during the calibration); capture the whole run")
    t, z, pwm, filled = rec.rows()
    return Record(np.array(t), np.array(z), np.array(pwm), events=[(0.0, tx) for tx in texts])


def calibrate_log(path, profile: Profile, base: PlantParams) -> Result:
    """Fit a recorded run; the mass, the sensor and the environment come from the base plant file."""
    rec = read_log(path)
    rec.neutral_us = profile.neutral_us
    lo, hi = cal.band(profile)
    if np.min(rec.u) < lo - 0.5 or np.max(rec.u) > hi + 0.5:
        raise ProfileError(f"--from-log {path}: PWM {np.min(rec.pwm):.0f}..{np.max(rec.pwm):.0f} µs leaves the profile's "
                           f"band {profile.neutral_us + lo:.0f}..{profile.neutral_us + hi:.0f} µs; use the profile the "
                           "vehicle flew (--profile)")
    return _result(rec, profile, base, f"the plant file {base.name}: mass_kg + added_mass_kg")


def calibrate_record(rec: Record, profile: Profile, base: PlantParams, mass_source: str) -> Result:
    """Fit a record taken live (`abcdepth calibrate --port`); the mass etc. from the base plant file."""
    return _result(rec, profile, base, mass_source)


def _result(rec: Record, profile: Profile, base: PlantParams, mass_source: str) -> Result:
    fit = _fit(rec, profile, base)
    pd = fitted_plant_dict(base, fit)
    prof = fitted_profile(profile, fit.u_l, fit.u_r)
    stop = stopping_distance(profile, plant_from_dict(pd, src="fitted plant"), fit.series.get("dist_peak_n", 0.0))
    return Result(rec, fit, prof, pd, fit_distribution_dict(pd, fit), stop, math.nan, sum(1 for _, e in rec.events if e.startswith("recovery")),
                  mass_source, prof.raw["bounds"] != profile.raw["bounds"])


def fitted_plant_dict(base: PlantParams, fit: Fit) -> dict:
    """The base plant file with the fitted vehicle and thruster values (mass, sensor, environment kept)."""
    d = copy.deepcopy(base.raw)
    d["name"] = f"{base.name}-calibrated"
    d["vehicle"].update(net_buoyancy_n=round(fit.B, 4), linear_damping_n_s_per_m=round(fit.d_l, 4),
                        quadratic_damping_n_s2_per_m2=round(fit.d_q, 4))
    u_cl, u_cr = d["thruster"]["saturation_us"]
    u_l = min(max(round(fit.u_l, 2), u_cl + 0.5), -0.01)
    u_r = max(min(round(fit.u_r, 2), u_cr - 0.5), 0.01)
    d["thruster"].update(time_constant_s=round(fit.tau, 4), deadzone_us=[u_l, u_r],
                         gain_n_per_us=[round(fit.g_l, 5), round(fit.g_r, 5)])
    plant_from_dict(d, src="fitted plant")
    return d


def fit_distribution_dict(plant_dict: dict, fit: Fit) -> dict:
    """A distribution file (docs/sweep.md) of the fitted plant's uncertainty: each fitted value drawn from a
    normal with the jackknife's standard deviation (or, where 5 of them would leave the key's domain,
    uniform over its 95 % interval clipped to it); every other key fixed at the fitted plant's value.
    `abcdepth sweep --plants FILE` draws plants from it."""
    from host.plant import PLANT_SCHEMA
    from host.sweep.dist import Distribution

    d = {"name": f"{plant_dict['name']}-uncertainty"}
    for sec, vals in plant_dict.items():
        if isinstance(vals, dict):
            d[sec] = {k: (list(v) if isinstance(v, list) else v) for k, v in vals.items()
                      if (sec, k) != ("environment", "seed")}

    def drawn(name, domain):
        v, sd = fit.value(name), fit.std[name]
        lo, hi = fit.ci[name]
        if not (math.isfinite(sd) and sd > 0):
            return v
        floor = {"pos": 1e-6 * abs(v), "nonneg": 0.0}.get(domain)
        if floor is None or v - 5.0 * sd > floor:
            return {"normal": [float(v), float(sd)]}
        return {"uniform": [float(max(lo, floor if domain == "nonneg" else max(floor, 1e-9))), float(max(hi, v))]}

    veh, th = d["vehicle"], d["thruster"]
    veh["net_buoyancy_n"] = drawn("B", "num")
    veh["linear_damping_n_s_per_m"] = drawn("d_l", "nonneg")
    veh["quadratic_damping_n_s2_per_m2"] = drawn("d_q", "nonneg")
    th["deadzone_us"] = [drawn("u_l", "num"), drawn("u_r", "num")]
    th["gain_n_per_us"] = [drawn("g_l", "pos"), drawn("g_r", "pos")]
    if fit.tau_identified:
        th["time_constant_s"] = drawn("tau", "pos")
    assert set(d) - {"name"} <= set(PLANT_SCHEMA)
    Distribution(d, "the fit's distribution").plant(0, 0)      # valid, and draws a valid plant
    return d


def fitted_profile(profile: Profile, u_l: float, u_r: float) -> Profile:
    """The profile with deadzone_us = [u_l, u_r]; omega1, omega2 scaled down if Remark 7's bound needs it."""
    data = copy.deepcopy(profile.raw)
    th = data["thruster"]
    th["deadzone_us"] = [round(float(u_l), 2), round(float(u_r), 2)]
    u_cl, u_cr = th["saturation_us"]
    lim = min(u_cr - th["deadzone_us"][1], th["deadzone_us"][0] - u_cl)
    if all(sec in data for sec in ("bounds", "initial", "fuzzy")):    # the ABC's sections (codegen/laws/abc_profile.py)
        b = data["bounds"]
        if b["omega1"] + b["omega2"] > lim:
            k = lim / (b["omega1"] + b["omega2"])
            b["omega1"] = math.floor(b["omega1"] * k * 1000) / 1000
            b["omega2"] = math.floor(b["omega2"] * k * 1000) / 1000
            data["initial"]["d_m_us"] = min(data["initial"]["d_m_us"], b["omega2"])
        n_rules = data["fuzzy"]["sets"] ** len(data["fuzzy"]["inputs"])
        cap = b["omega1"] / math.sqrt(n_rules)
        data["initial"]["theta_us"] = max(-cap, min(cap, data["initial"]["theta_us"]))
    return profile_from_dict(data, src=f"{profile.source or profile.name} (calibrated)")


def stopping_distance(profile: Profile, plant: PlantParams, dist_peak_n: float = 0.0) -> float:
    """The stated stopping distance (m): how far past a trigger line the vehicle goes before the hold turns it.

    Simulated on `plant` (noise-free, constant slopes) with a constant outward force of
    `dist_peak_n`: the vehicle arrives at the trigger line at the terminal speed of the extreme
    command in that direction, then the profile's PID holds the envelope's centre, as in the
    procedure.  Stated as STOP_FACTOR x the simulated overshoot + STOP_ALLOWANCE_M.
    """
    env = cal.envelope(profile)
    lo, hi = cal.band(profile)
    worst = 0.0
    for direction in (-1, +1):       # -1: rising out through the top trigger line (towards the surface)
        b_eff = plant.buoyancy - direction * dist_peak_n
        p = plant.with_changes(vehicle={"net_buoyancy_n": b_eff}, sensor={"noise_m": 0.0, "resolution_m": 0.0},
                               environment={"disturbance_n": 0.0}, thruster={"gain_variation": 0.0})
        line = env["trigger_low_m"] if direction < 0 else env["trigger_high_m"]
        z0 = line + 4.0 if direction < 0 else max(0.05, line - 4.0)
        pl = Plant(p, z0=z0)
        pid = FloatController(profile, "pid")
        st = pid.init()
        u_push = lo if direction < 0 else hi
        crossed, over, t = False, 0.0, 0.0
        while t < 120.0:
            z = pl.measure()
            if not crossed and (z - line) * direction >= 0:
                crossed = True
                st = pid_law.restart_hold(st, z, 0.0)
            st, out = pid.step(st, z, env["centre_m"])
            u = min(max(out.u, lo), hi) if crossed else u_push
            pl.advance(u, profile.dt)
            t += profile.dt
            if crossed:
                over = max(over, (pl.z - line) * direction)
                if pl.w * direction < 0 and t > 1.0:
                    break
        worst = max(worst, over)
    return STOP_FACTOR * worst + STOP_ALLOWANCE_M


def disturbed_distribution(dist_max: float = 0.5, dist_period=(15.0, 60.0), gain_var_max: float = 0.15,
                           gain_period=(60.0, 180.0)):
    """The sweep's default plant distribution (host/plants/sweeps/default.toml) with a periodic disturbance
    (amplitude uniform in [0, dist_max] N, period uniform in dist_period s) and a slow variation of both
    thrust slopes (relative amplitude uniform in [0, gain_var_max], period uniform in gain_period s) drawn
    too: the plant file's [environment] disturbance_n, disturbance_period_s and [thruster]
    gain_variation, gain_variation_period_s (bench/calib_bench.py, the tests)."""
    from codegen.profile import read_toml
    from host.sweep.dist import SWEEP_DIR, Distribution

    data = read_toml(SWEEP_DIR / "default.toml", "distribution")
    data["name"] = "calib"
    data["environment"] = {"disturbance_n": {"uniform": [0.0, float(dist_max)]},
                           "disturbance_period_s": {"uniform": [float(x) for x in dist_period]}}
    data["thruster"]["gain_variation"] = {"uniform": [0.0, float(gain_var_max)]}
    data["thruster"]["gain_variation_period_s"] = {"uniform": [float(x) for x in gain_period]}
    return Distribution(data, "default.toml with a disturbance and drifting slopes")


def errors(fit: Fit, plant: PlantParams) -> dict:
    """Fit minus truth: dead-zone edges in µs, B in N, the rest in per cent of the true value."""
    pc = lambda a, b: 100.0 * (a / b - 1.0) if b else math.nan  # noqa: E731
    return {"u_l": fit.u_l - plant.u_l, "u_r": fit.u_r - plant.u_r, "g_l": pc(fit.g_l, plant.g_l),
            "g_r": pc(fit.g_r, plant.g_r), "B": fit.B - plant.buoyancy, "d_l": pc(fit.d_l, plant.d_lin),
            "d_q": pc(fit.d_q, plant.d_quad), "tau": pc(fit.tau, plant.tau)}


def e1_ratio(profile: Profile, plant: PlantParams, fitted: Profile) -> dict:
    """E1 RMSE with the calibrated profile / with the true dead-zone, for the ABC (compensated) and the PID."""
    from host.experiments import E1_SCHEDULE, WARMUP_S
    from host.metrics import window_metrics
    from host.sim import simulate

    true = fitted_profile(profile, plant.u_l, plant.u_r)
    out = {}
    for ctl in ("abc", "pid"):
        r = [window_metrics(simulate(p, plant, ctl, 0.5, E1_SCHEDULE, 85.0, warmup=WARMUP_S), 0.0, 85.0, 0.5)["rmse_m"]
             for p in (fitted, true)]
        out[ctl] = r[0] / r[1]
    return out


__all__ = ["Result", "calibrate_plant", "calibrate_log", "calibrate_record", "read_log", "read_tlog", "load_base_plant", "fitted_plant_dict", "fitted_profile",
           "stopping_distance", "disturbed_distribution", "errors", "e1_ratio", "NotIdentifiable", "CalibrationAbort", "Faults"]
