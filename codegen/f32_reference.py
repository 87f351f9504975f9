"""Float32 twin of the ABC step: numpy float32 scalars, the exact arithmetic of the generated f32 C.

The `numeric = "f32"` variant of the generated controller (templates abc_controller_f32.c.j2,
abc_config_f32.h.j2) is for users who prefer the Cortex-M4F's single-precision FPU.  This
twin performs the same IEEE-754 single-precision operations in the same order as that C,
so the two agree bit for bit when the C is compiled with ``-ffp-contract=off`` (no fused
multiply-add) on a target whose float is IEEE binary32 with round-to-nearest (x86-64 SSE,
the M4F's FPv4-SP).  Every operation is +, -, *, / or sqrt, which IEEE-754 rounds
correctly on both sides; exp() is not taken from a libm (implementations differ in the
last bit) but computed here and in the C by one fixed sequence (`exp_neg`).

The stages and their order are those of codegen/fixed_reference.py (reciprocals multiplied,
one division per normalisation and per projection); inputs are the depth and set-point in
integer µm; the output is the whole state after the step.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields, make_dataclass

import numpy as np

from .contract import INT_STATE_FIELDS, STATE, STATE_NAMES
from .profile import Profile, ProfileError
from .law.f32 import c_float  # noqa: F401  (the C float literal: one home, the law language's)
from .reference import estimator_gains

F = np.float32
# the C struct's field order and which fields stay integers: codegen/contract.py
F32_STATE_FIELDS = STATE_NAMES
INT_FIELDS = INT_STATE_FIELDS

# exp(-q): q = n ln2 + r with |r| <= ln2/2, exp(-r) by its Taylor polynomial of degree 7
# (truncation below 6e-9 relative, under half an ulp of float32), times 2^-n from a table.
LN2_HI = 0.693145751953125  # 0x3f317200: n * LN2_HI is exact for n < 256
LN2_LO = 1.428606820309417e-06
INV_LN2 = 1.4426950408889634
EXP_COEFFS = tuple((-1.0) ** k / math.factorial(k) for k in range(7, -1, -1))  # c7 ... c0 (Horner order)


def f32_bits(x) -> int:
    """The IEEE-754 binary32 bit pattern of x (as an unsigned int)."""
    return struct.unpack("<I", struct.pack("<f", float(x)))[0]


def ulp_diff(a, b) -> int:
    """Distance in units in the last place between two float32 values (0 = identical bits)."""
    def ordered(x):
        u = f32_bits(x)
        return u if u < 0x80000000 else 0x80000000 - u  # monotone map of the bit patterns
    return abs(ordered(a) - ordered(b))


@dataclass(frozen=True)
class F32Design:
    """Every constant of the f32 step, already rounded to float32 (the C gets the same bits)."""

    consts: dict          # name -> np.float32 (scalar constants)
    centres: tuple        # per input: tuple of np.float32 (length units)
    inv_sigma: tuple      # per input: np.float32 (1 / sigma in length units)
    pow2_neg: tuple       # 2^-n for n = 0 ... EXP_N_MAX, np.float32 (exact)
    ints: dict            # sizes, switches, integer limits
    slots: tuple = ()     # the law's gains: st->gains[0 ...] (float32 values)
    defaults: tuple = ()  # their profile values, np.float32

    # st->gains[len(slots) ...]: the constants derived from the gains (F32ABC.derive, derive_gains in the C)
    DERIVED = ("TWO_LAM", "LAM2", "INV_EPS", "DT_GAMMA", "DT_KAPPA")

    @property
    def n_gains(self) -> int:
        return len(self.slots) + len(self.DERIVED)


def f32_design(profile: Profile, compensation: bool | None = None) -> F32Design:
    p = profile
    comp = p.deadzone_compensation if compensation is None else compensation
    g, h, k = estimator_gains(p.estimator_bandwidth_hz, p.dt)
    L, dt = p.length_unit_m, p.dt
    consts = {
        "UM": 1e-6, "DT": dt, "DT2H": 0.5 * dt * dt, "EST_G": g, "EST_H": h / dt, "EST_K": 2.0 * k / (dt * dt),
        "WN2": p.reference_wn ** 2, "TWO_WN": 2.0 * p.reference_wn, "INV_L": 1.0 / L, "OM1": p.omega1, "OM2": p.omega2, "U_L": p.u_l, "U_R": p.u_r, "U_CL": p.u_cl,
        "U_CR": p.u_cr, "THETA0": p.theta0_us, "DM0": p.d_m0_us, "LN2_HI": LN2_HI, "LN2_LO": LN2_LO,
        "INV_LN2": INV_LN2,
    }
    consts = {n: F(v) for n, v in consts.items()}
    centres = tuple(tuple(F(c / L) for c in row) for row in p.fuzzy_centres)
    inv_sigma = tuple(F(L / w) for w in p.fuzzy_widths)
    # largest exponent argument: an input clamped to one outer centre, seen from the other
    q_max = max(0.5 * ((float(c[-1]) - float(c[0])) * float(s)) ** 2 for c, s in zip(centres, inv_sigma))
    n_max = int(q_max / math.log(2.0)) + 2
    lo, hi = p.depth_range_m
    if hi * 1e6 > 2**31 - 1 or lo * 1e6 < -(2**31 - 1):
        raise ProfileError(f"{p.source}: [sensor] depth_range_m {list(p.depth_range_m)} m does not fit int32 µm")
    ints = {
        "N_IN": len(p.fuzzy_inputs), "N_SETS": p.fuzzy_sets, "N_RULES": p.n_rules,
        "IN_SRC": tuple(0 if n == "e" else 1 for n in p.fuzzy_inputs), "COMP": 1 if comp else 0,
        "SHAPING_STEP": 1 if p.reference_shaping == "step" else 0, "EXP_N_MAX": n_max,
        "Z_LO": int(math.ceil(lo * 1e6)), "Z_HI": int(math.floor(hi * 1e6)),
        "PWM_NEUTRAL": int(round(p.neutral_us)), "PWM_LO_INC": int(math.ceil(p.u_cl)),
        "PWM_HI_INC": int(math.floor(p.u_cr)),
    }
    from .contract import TUNABLE_BY_LAW

    slots = tuple(g.key for g in TUNABLE_BY_LAW[p.law])
    return F32Design(consts, centres, inv_sigma, tuple(F(2.0 ** -n) for n in range(n_max + 1)), ints, slots,
                     tuple(F(p.gain_value(k)) for k in slots))


class _F32StateMethods:
    """The f32 controller state: np.float32 scalars/tuples, ints where the C has integers.

    Equality is bit equality of every field (so -0.0 != 0.0 and NaN == NaN when the bits agree).
    """

    def as_dict(self) -> dict:
        """Fields as ints: integers as they are, floats as their bit patterns."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in INT_FIELDS:
                out[f.name] = int(v)
            elif isinstance(v, tuple):
                out[f.name] = tuple(f32_bits(x) for x in v)
            else:
                out[f.name] = f32_bits(v)
        return out

    def __eq__(self, other) -> bool:
        return isinstance(other, F32State) and self.as_dict() == other.as_dict()

    def __ne__(self, other) -> bool:
        return not self == other

    __hash__ = None  # type: ignore[assignment]


F32State = make_dataclass(
    "F32State", [(f.name, tuple if f.length else (int if f.name in INT_FIELDS else np.float32)) for f in STATE],
    bases=(_F32StateMethods,), frozen=True, eq=False)
F32State.__module__ = __name__
F32State.__doc__ = _F32StateMethods.__doc__


def exp_neg(q, k: dict, pow2: tuple):
    """exp(-q) for q >= 0 in float32, the sequence of the C's abc_exp_neg."""
    n = int(q * k["INV_LN2"] + F(0.5))  # q >= 0: truncation rounds half up
    if n >= len(pow2):
        return F(0.0)
    fn = F(n)
    r = (q - fn * k["LN2_HI"]) - fn * k["LN2_LO"]
    p = F(EXP_COEFFS[0])
    for c in EXP_COEFFS[1:]:
        p = p * r + F(c)
    return p * pow2[n]


def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


class F32ABC:
    """The ABC in float32 (Python twin of the generated f32 C)."""

    name = "ABC_f32"

    def __init__(self, profile: Profile, compensation: bool | None = None, fd: F32Design | None = None):
        self.p = profile
        self.d = fd or f32_design(profile, compensation)
        self.K0, self.I = self.d.consts, self.d.ints
        self.K = self.use_gains(self.derive(self.d.defaults))

    # ---- the run-time gains (st.gains; docs/model.md, "Tunable gains") -----------------------
    def derive(self, vals) -> tuple:
        """st.gains for the gains `vals` (float32, slot order): the values, then what the C's
        derive_gains computes from them, in the same float32 operations."""
        v = dict(zip(self.d.slots, vals))
        lam, eps = v["lambda"], v["epsilon"]
        dt = self.K0["DT"]
        return tuple(vals) + (F(2.0) * lam, lam * lam, F(1.0) / eps, dt * v["gamma"], dt * v["kappa"])

    def use_gains(self, gains: tuple) -> dict:
        """The constants of a step with these run-time gains (EPS is the epsilon slot itself)."""
        n = len(self.d.slots)
        k = dict(self.K0)
        k.update(zip(F32Design.DERIVED, gains[n:]))
        k["EPS"] = gains[self.d.slots.index("epsilon")]
        self.K = k
        return k

    @property
    def tunables(self) -> tuple:
        return self.p.tunable

    def tunable_set(self, st, idx: int, value: float):
        """abc_tunable_set: (True, state with the gain in force from the next step) when float32(value)
        is inside the box (NaN fails both comparisons); else (False, st)."""
        from dataclasses import replace

        from .fixedpoint import f32_bits_of, f32_value

        if not 0 <= idx < len(self.p.tunable):
            return False, st
        t = self.p.tunable[idx]
        v = F(f32_value(f32_bits_of(value)))
        if not (v >= F(t.lo) and v <= F(t.hi)):
            return False, st
        if v == F(0.0):
            v = F(0.0)  # -0 -> +0
        vals = list(st.gains[:len(self.d.slots)])
        vals[self.d.slots.index(t.key)] = v
        return True, replace(st, gains=self.derive(vals))

    def tunable_get(self, st, idx: int) -> float:
        if not 0 <= idx < len(self.p.tunable):
            return float("nan")
        return float(st.gains[self.d.slots.index(self.p.tunable[idx].key)])

    def init(self) -> F32State:
        I, K, z = self.I, self.K0, F(0.0)
        n, m = I["N_RULES"], I["N_IN"] * I["N_SETS"]
        return F32State(0, 0, 0, z, z, z, z, z, z, (K["THETA0"],) * n, K["DM0"], 0, 0, z, z, z, z, z, z,
                        (z,) * m, z, (z,) * n, z, z, z, z, I["PWM_NEUTRAL"], z, 0, self.derive(self.d.defaults))

    # ---- one function per stage, mirrored one to one in abc_controller_f32.c.j2 ----------
    def estimator(self, z, v, a, zmf):
        K = self.K
        zp = z + (v * K["DT"] + a * K["DT2H"])
        vp = v + a * K["DT"]
        res = zmf - zp
        return zp + res * K["EST_G"], vp + res * K["EST_H"], a + res * K["EST_K"]

    def reference(self, r, r1, zdf):
        K = self.K
        if self.I["SHAPING_STEP"]:
            return zdf, F(0.0), F(0.0)
        r2 = (zdf - r) * K["WN2"] - r1 * K["TWO_WN"]
        r1n = r1 + r2 * K["DT"]
        return r + r1n * K["DT"], r1n, r2

    def surface(self, z, v, a, r, r1, r2):
        K = self.K
        e, e1, e2 = (z - r) * K["INV_L"], (v - r1) * K["INV_L"], (a - r2) * K["INV_L"]
        s = (e2 + e1 * K["TWO_LAM"]) + e * K["LAM2"]
        if s >= K["EPS"]:
            satv = F(1.0)
        elif s <= -K["EPS"]:
            satv = F(-1.0)
        else:
            satv = s * K["INV_EPS"]
        return e, e1, e2, s, satv, s - satv * K["EPS"]

    def fuzzy(self, e, e1):
        I, d = self.I, self.d
        mu = []
        for i in range(I["N_IN"]):
            x = e if I["IN_SRC"][i] == 0 else e1
            cen = d.centres[i]
            xc = _clamp(x, cen[0], cen[-1])
            for c in cen:
                dd = (xc - c) * d.inv_sigma[i]
                mu.append(exp_neg((dd * dd) * F(0.5), self.K, d.pow2_neg))
        ns = I["N_SETS"]
        w = list(mu[:ns])
        for i in range(1, I["N_IN"]):
            w = [a * b for a in w for b in mu[i * ns:(i + 1) * ns]]
        total = F(0.0)
        for x in w:
            total = total + x
        rec = F(1.0) / total
        return tuple(mu), total, tuple(x * rec for x in w)

    def control(self, theta, xi, dm, satv):
        I, K = self.I, self.K
        fz = F(0.0)
        for t, x in zip(theta, xi):
            fz = fz + t * x
        u_c0 = -fz - dm * satv
        if I["COMP"]:
            u_c = u_c0 + (K["U_R"] if u_c0 >= F(0.0) else K["U_L"])
        else:
            u_c = u_c0
        u = _clamp(u_c, K["U_CL"], K["U_CR"])
        inc = int(u + F(0.5)) if u >= F(0.0) else int(u - F(0.5))  # round half away from zero
        return fz, u_c0, u_c, u, I["PWM_NEUTRAL"] + _clamp(inc, I["PWM_LO_INC"], I["PWM_HI_INC"])

    def adapt(self, theta, xi, dm, s_eps):
        K = self.K
        ga = s_eps * K["DT_GAMMA"]
        th = [t + ga * x for t, x in zip(theta, xi)]
        n2 = F(0.0)
        for t in th:
            n2 = n2 + t * t
        norm = np.sqrt(n2)
        projected = 0
        if norm > K["OM1"]:
            projected = 1
            scale = K["OM1"] / norm
            th = [t * scale for t in th]
        inc = (-s_eps if s_eps < F(0.0) else s_eps) * K["DT_KAPPA"]
        return tuple(th), _clamp(dm + inc, F(0.0), K["OM2"]), norm, projected

    def step(self, st: F32State, z_um: int, zd_um: int) -> F32State:
        self.use_gains(st.gains)
        I, K = self.I, self.K
        zm = _clamp(z_um, I["Z_LO"], I["Z_HI"])
        zd = _clamp(zd_um, I["Z_LO"], I["Z_HI"])
        clamps = st.input_clamps + (zm != z_um) + (zd != zd_um)
        zmf, zdf = F(zm) * K["UM"], F(zd) * K["UM"]
        if not st.started:
            z, v, a = zmf, F(0.0), F(0.0)
            r, r1 = (zdf if I["SHAPING_STEP"] else zmf), F(0.0)
        else:
            z, v, a = self.estimator(st.z, st.v, st.a, zmf)
            r, r1 = st.r, st.r1
        r, r1, r2 = self.reference(r, r1, zdf)
        e, e1, e2, s, satv, s_eps = self.surface(z, v, a, r, r1, r2)
        mu, w_sum, xi = self.fuzzy(e, e1)
        fz, u_c0, u_c, u, pwm = self.control(st.theta, xi, st.dm, satv)
        theta, dm, norm, projected = self.adapt(st.theta, xi, st.dm, s_eps)
        return F32State(1, 0, clamps, z, v, a, r, r1, r2, theta, dm, zm, zd, e, e1, e2, s, s_eps, satv,
                        mu, w_sum, xi, fz, u_c0, u_c, u, pwm, norm, projected, st.gains)


def as_f32state(d: dict) -> F32State:
    """An F32State from plain values (floats become float32; floats must be float32-exact)."""
    vals = {}
    for k, v in d.items():
        if k in INT_FIELDS:
            vals[k] = int(v)
        elif isinstance(v, (list, tuple)):
            vals[k] = tuple(F(x) for x in v)
        else:
            vals[k] = F(v)
    return F32State(**vals)


F32State.from_values = staticmethod(as_f32state)  # the state type builds itself from a C struct's values
