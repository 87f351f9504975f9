"""The paper's PID baseline: PID on e = z-hat - r with dead-zone compensation, saturation and
conditional-integration anti-windup, on the shared front end (estimator, set-point shaping).

Units: depths µm, rates µm/s, commands µs; the profile's gains are per metre (kp µs/m, ki µs/(m s),
kd µs s/m) and enter as gain x 1e-6 per µm.
"""
from __future__ import annotations

import math

from codegen.law import LawError, clip, deadzone, round_int, select

from . import front

NAME = "pid"
TITLE = "PID"
NUMERICS = ("fixed",)
PROFILE = "pid"      # its bundled profile
#: its profile section (codegen/profile.py's schema kinds)
SECTIONS = {"pid": {"kp_us_per_m": "nonneg", "ki_us_per_m_s": "nonneg", "kd_us_s_per_m": "nonneg",
                    "integral_limit_us": "pos"}}
#: the DEBUG_FLOAT_ARRAY the firmware sends: name, id, the law's own values (SI units)
TELEMETRY = ("PIDSTATE", 2, ("e_m", "e_rate_m_s", "integral_us", "u_c0_us"))


def _box(v: float) -> tuple:
    return (0.5 * v, 2.0 * v) if v > 0 else (0.0, 1.0)


def build(L, p):
    zm, zd = front.inputs(L, p)
    z, v, a = front.estimator(L, p, zm)
    r, r1, r2 = front.shaping(L, p, zd, zm)
    # in flight inside the profile's [tunable] box, else a factor 2 each way of the profile's value
    g = p.raw["pid"]
    kp = L.tunable("kp", "pid.kp_us_per_m", "PID_KP", "µs/m", "proportional gain", box=_box(g["kp_us_per_m"]))
    ki = L.tunable("ki", "pid.ki_us_per_m_s", "PID_KI", "µs/(m s)", "integral gain", box=_box(g["ki_us_per_m_s"]))
    kd = L.tunable("kd", "pid.kd_us_s_per_m", "PID_KD", "µs s/m", "derivative gain", box=_box(g["kd_us_s_per_m"]))
    lim = g["integral_limit_us"]
    if not lim > 0:
        raise LawError("[pid] integral_limit_us must be > 0; raise it")
    integ = L.state("integral", 0.0, bound=(-lim, lim), unit="µs", doc="integral term I (ki times the integral of e)")
    with L.eq("P1", "e = z-hat - r, e' = v-hat - r'"):
        e = L.let("e", z - r, "µm", "e = z-hat - r")
        e1 = L.let("e1", v - r1, "µm/s", "e' = v-hat - r'")
    with L.eq("P2", "u_c0 = -(kp e + I + kd e') (+ the nominal model's feed-forward)"):
        pt = L.let("p_term", (kp * 1e-6) * e, "µs", "kp e")
        dt_ = L.let("d_term", (kd * 1e-6) * e1, "µs", "kd e'")
        u0 = -(pt + integ + dt_)
        x = p.ext
        if x["feedforward"]:
            mass = L.param("ff_mass", "extensions.ff_mass_kg", "kg", value=x["ff_mass_kg"])
            damp = L.param("ff_damping", "extensions.ff_damping_n_s_per_m", "N s/m", value=x["ff_damping_n_s_per_m"])
            gain = L.param("ff_gain", "extensions.ff_gain_n_per_us", "N/µs", value=x["ff_gain_n_per_us"])
            u0 = u0 + (mass * 1e-6 / gain) * r2 + (damp * 1e-6 / gain) * r1
        u_c0 = L.let("u_c0", u0, "µs", "u_c0")
    with L.eq("31", "dead-zone translation: u_c0 + u_r for u_c0 >= 0, u_c0 + u_l below"):
        u_c = L.let("u_c", deadzone(u_c0, p.u_l, p.u_r) if p.deadzone_compensation else u_c0, "µs",
                    "after dead-zone translation")
    with L.eq("17", "saturation to [u_cl, u_cr]; the PWM pulse in whole µs"):
        u = L.let("u", clip(u_c, p.u_cl, p.u_cr), "µs", "after saturation")
        L.let("pwm", p.neutral_us + clip(round_int(u), math.ceil(p.u_cl), math.floor(p.u_cr)), "µs", "PWM pulse")
    with L.eq("P3", "anti-windup: hold I while u is saturated the way e pushes it; else I + dt ki e, clamped"):
        held = ((u >= p.u_cr) & (e < 0.0)) | ((u <= p.u_cl) & (e > 0.0))
        L.let("aw_held", select(held, 1.0, 0.0), "", "1 if the anti-windup held the integral this step")
        L.next(integ, select(held, integ, clip(integ + (ki * (p.dt * 1e-6)) * e, -lim, lim)))
    L.telemetry_value("e_m", e, 1e-6)
    L.telemetry_value("e_rate_m_s", e1, 1e-6)
    L.telemetry_value("integral_us", integ)
    L.telemetry_value("u_c0_us", u_c0)
    Lm = 1e-6 / p.length_unit_m
    L.report("e", e, Lm)
    L.report("e1", e1, Lm)
    L.report("u_c0", u_c0)
    L.report("norm", integ)
    L.report("z", z, 1e-6)
    L.report("r", r, 1e-6)


# ---- for the calibration procedure, which holds depth with this law (host/calibrate) -------------
def restart_hold(st: dict, z_m: float, integral_us: float) -> dict:
    """The float64 state with the set-point shaping restarted at depth z_m (at rest) and the integral
    set: a depth hold that starts from here."""
    out = with_integral(st, integral_us)
    if "r" in out:
        out.update(r=z_m * 1e6, r1=0.0)
    return out


def with_integral(st: dict, integral_us: float) -> dict:
    """The float64 state with the integral term set (µs)."""
    return dict(st, integral=float(integral_us))


def integral_of(st: dict) -> float:
    """The integral term of a float64 state, µs."""
    return float(st["integral"])
