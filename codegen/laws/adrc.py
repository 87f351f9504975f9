"""Linear active disturbance rejection control (ADRC): a third-order linear extended state observer
(depth, rate, total disturbance) on the measured depth, and the control law of Gao's bandwidth
parameterisation (Z. Gao, "Scaling and bandwidth-parameterization based controller tuning",
Proc. American Control Conference 2003, pp. 4989-4996; docs/laws.md):

    observer gains  beta1 = 3 w_o, beta2 = 3 w_o^2, beta3 = w_o^3 (all three poles at -w_o),
    controller      u0 = (w_c^2 (r - z1) + 2 w_c (r' - z2) + r'' - z3) / b0,

on the shared set-point shaping (r, r', r''), then the dead-zone translation and the saturation of
the ABC and the PID.  The observer's input is the command actually applied after the clip, with
the translation taken out (what the thrust answers to), so the clip cannot wind up the observer.
Units: depths µm, rates µm/s, accelerations and z3 µm/s^2, commands µs, b0 µm/s^2 per µs.
"""
from __future__ import annotations

import math

from codegen.law import LawError, clip, deadzone, round_int, select

from . import front

NAME = "adrc"
TITLE = "ADRC"
NUMERICS = ("fixed", "f32")
PROFILE = "adrc"
TELEMETRY = ("ADRCSTATE", 3, ("z1_m", "z2_m_s", "z3_m_s2", "u0_us"))


def build(L, p):
    zm, zd = front.inputs(L, p)
    r, r1, r2 = front.shaping(L, p, zd, zm)
    dt = p.dt
    wo = L.param("omega_o", "adrc.omega_o_rad_s", "rad/s", "observer bandwidth")
    b0 = L.param("b0", "adrc.b0_m_s2_per_us", "m/s^2 per µs", "input gain: acceleration per µs of command")
    w_o, b0_v = wo.val, b0.val * 1e6                 # the observer's coefficients are fixed: a filter block
    if not (w_o > 0 and w_o * dt < 1.0 and b0_v > 0):
        raise LawError("[adrc] omega_o_rad_s must be in (0, 1/dt) and b0_m_s2_per_us > 0; fix the profile")
    wc = L.tunable("omega_c", "adrc.omega_c_rad_s", "ADRC_WC", "rad/s", "controller bandwidth", positive=True,
                   box=lambda v: (0.5 * v, 2.0 * v))
    lo_u, hi_u = p.u_cl - max(p.u_r, 0.0), p.u_cr - min(p.u_l, 0.0)
    z1 = L.state("z1", unit="µm", doc="observer: depth")
    z2 = L.state("z2", unit="µm/s", doc="observer: rate")
    z3 = L.state("z3", unit="µm/s^2", doc="observer: total disturbance")
    u_obs = L.state("u_obs", 0.0, bound=(lo_u, hi_u), unit="µs", doc="the command the observer takes (last step's)")
    b1, b2, b3 = 3.0 * w_o, 3.0 * w_o * w_o, w_o ** 3
    with L.eq("ESO", "z1 += dt (z2 - b1 e); z2 += dt (z3 + b0 u - b2 e); z3 += dt (-b3 e), e = z1 - y"):
        e_o = z1 - zm
        z1n = select(L.started, z1 + dt * (z2 - b1 * e_o), zm)
        z2n = select(L.started, z2 + dt * (z3 + b0_v * u_obs - b2 * e_o), 0.0)
        z3n = select(L.started, z3 - (dt * b3) * e_o, 0.0)
    L.next(z1, z1n)
    L.next(z2, z2n)
    L.next(z3, z3n)
    L.filter("observer", (z1, z2, z3), (zm, u_obs))
    with L.eq("C1", "u0 = (w_c^2 (r - z1) + 2 w_c (r' - z2) + r'' - z3) / b0"):
        u0 = L.let("u0", ((wc * wc * (1.0 / b0_v)) * (r - z1n) + (wc * (2.0 / b0_v)) * (r1 - z2n)
                          + (1.0 / b0_v) * (r2 - z3n)), "µs", "ADRC command before the dead-zone")
    with L.eq("31", "dead-zone translation: u0 + u_r for u0 >= 0, u0 + u_l below"):
        u_c = L.let("u_c", deadzone(u0, p.u_l, p.u_r) if p.deadzone_compensation else u0, "µs")
    with L.eq("17", "saturation to [u_cl, u_cr]; the PWM pulse in whole µs"):
        u = L.let("u", clip(u_c, p.u_cl, p.u_cr), "µs", "after saturation")
        L.let("pwm", p.neutral_us + clip(round_int(u), math.ceil(p.u_cl), math.floor(p.u_cr)), "µs", "PWM pulse")
    with L.eq("ESO-u", "the observer's next input: the applied command, the translation taken out"):
        off = select(u0 >= 0.0, p.u_r, p.u_l) if p.deadzone_compensation else 0.0
        L.next(u_obs, u - off)
    L.telemetry_value("z1_m", z1, 1e-6)
    L.telemetry_value("z2_m_s", z2, 1e-6)
    L.telemetry_value("z3_m_s2", z3, 1e-6)
    L.telemetry_value("u0_us", u0)
    L.report("e", z1, 1e-6 / p.length_unit_m)
    L.report("u_c0", u0)
    L.report("z", z1, 1e-6)
    L.report("r", r, 1e-6)
