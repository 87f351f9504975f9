"""Fixed-point twin of the ABC step: Python integers, the exact arithmetic of the generated C.

Same sequence of operations as codegen/reference.py (`ABC.step`) and as the template
codegen/templates/abc_controller.c.j2, on the formats of codegen/fixed_design.py, with the
primitives of codegen/fixedpoint.py.  Inputs are the depth and set-point in integer µm;
the output is the whole state after the step (every signal), so that a lockstep
comparison can look at each one.
"""
from __future__ import annotations

from dataclasses import fields, make_dataclass, replace

from . import fixedpoint as fx
from .contract import STATE, STATE_NAMES, state_for
from .fixed_design import FixedDesign, design
from .profile import Profile

# field order = the C struct's order (abc_state_t), declared once in codegen/contract.py
STATE_FIELDS = STATE_NAMES


def _as_dict(self) -> dict:
    return {f.name: getattr(self, f.name) for f in fields(self)}


def _state_type(name: str, state_fields, doc: str):
    """A frozen dataclass of the contract's state fields (ints; sequences are tuples) that builds itself
    from a C struct's values (`from_values`: a dict of the same fields, lists become tuples)."""
    cls = make_dataclass(name, [(f.name, tuple if f.length else int) for f in state_fields], frozen=True,
                         namespace={"as_dict": _as_dict, "__doc__": doc})
    cls.__module__ = __name__
    cls.from_values = staticmethod(
        lambda d: cls(**{k: tuple(v) if isinstance(v, (list, tuple)) else int(v) for k, v in d.items()}))
    return cls


FState = _state_type("FState", STATE, "The fixed-point controller state (all int; sequences are tuples).")


def _clamp(x: int, lo: int, hi: int) -> int:
    return lo if x < lo else hi if x > hi else x


class FixedFrontEnd:
    """The stages every law shares (input clamp, estimator, set-point shaping), mirrored one to one in
    codegen/templates/_front_end.c.j2; a law's twin adds its own stages."""

    name = "fixed"
    make_design = staticmethod(design)

    def __init__(self, profile: Profile, compensation: bool | None = None, fd: FixedDesign | None = None):
        self.p = profile
        self.d = fd or self.make_design(profile, compensation)
        self.I = self.d.ints
        self.K0 = {n: c.q for n, c in self.d.consts.items()}   # the compile-time constants
        self._k_cache: dict = {}
        self.K = self.use_gains(self.init_gains())

    # ---- the run-time gains (st.gains; docs/model.md, "Tunable gains") -----------------------
    def init_gains(self) -> tuple[int, ...]:
        """st.gains after abc_init: the profile's values (float32 bits), then what is derived from them."""
        return self.d.gains_vector(self.d.default_bits())

    def use_gains(self, gains: tuple[int, ...]) -> dict:
        """The constants of a step with these run-time gains: the compile-time ones and the derived."""
        k = self._k_cache.get(gains)
        if k is None:
            n = len(self.d.slots)
            k = {**self.K0, **dict(zip(self.d.gains, gains[n:]))}
            if len(self._k_cache) > 256:
                self._k_cache.clear()
            self._k_cache[gains] = k
        self.K = k
        return k

    @property
    def tunables(self) -> tuple:
        """The profile's [tunable] gains (codegen.profile.Tunable: key, param, lo, hi, default), index order."""
        return self.p.tunable

    def tunable_set(self, st, idx: int, value: float):
        """abc_tunable_set: (True, the state with the gain applied from the next step on) when value
        (rounded to float32, as the C argument is) is finite and inside the box; else (False, st)."""
        if not 0 <= idx < len(self.p.tunable):
            return False, st
        t = self.p.tunable[idx]
        b = fx.f32_bits_of(value)
        if not fx.f32_in_box(b, fx.f32_bits_of(t.lo), fx.f32_bits_of(t.hi)):
            return False, st
        if b == 0x80000000:
            b = 0  # -0 -> +0
        n = len(self.d.slots)
        bits = [x & 0xFFFFFFFF for x in st.gains[:n]]
        bits[self.d.slots.index(t.key)] = b
        return True, replace(st, gains=self.d.gains_vector(tuple(bits)))

    def tunable_get(self, st, idx: int) -> float:
        """abc_tunable_get: the float32 value in force (NaN for an index beyond the table)."""
        if not 0 <= idx < len(self.p.tunable):
            return float("nan")
        return fx.f32_value(st.gains[self.d.slots.index(self.p.tunable[idx].key)])

    def front(self, st, z_um: int, zd_um: int, sat):
        """Inputs clamped to the sensor range, estimator (or its start at the measurement), shaping:
        (zm, zd, input clamps so far, z, v, a, r, r1, r2)."""
        I = self.I
        zm = _clamp(z_um, I["Z_LO"], I["Z_HI"])
        zd = _clamp(zd_um, I["Z_LO"], I["Z_HI"])
        clamps = st.input_clamps + (zm != z_um) + (zd != zd_um)
        if not st.started:
            z, v, a = fx.sat32(zm << self.d.f("z"), sat), 0, 0
            r0 = zd if I["SHAPING_STEP"] else zm
            r, r1 = fx.sat32(r0 << self.d.f("z"), sat), 0
        else:
            z, v, a = self.estimator(st.z, st.v, st.a, zm, sat)
            r, r1 = st.r, st.r1
        r, r1, r2 = self.reference(r, r1, zd, sat)
        return zm, zd, clamps, z, v, a, r, r1, r2

    # ---- one function per stage, mirrored one to one in the C template ----------------
    def estimator(self, z, v, a, zm, sat):
        """Alpha-beta-gamma predict-correct (Remark 2)."""
        I, K = self.I, self.K
        zp = fx.add_sat(z, fx.add_sat(fx.mul_q(v, K["DT"], I["SH_V_DT_Z"], sat),
                                      fx.mul_q(a, K["DT2H"], I["SH_A_DT2H_Z"], sat), sat), sat)
        vp = fx.add_sat(v, fx.mul_q(a, K["DT"], I["SH_A_DT_V"], sat), sat)
        res = fx.sub_sat(fx.sat32(zm << self.d.f("z"), sat), zp, sat)
        z2 = fx.add_sat(zp, fx.mul_q(res, K["EST_G"], I["SH_Z_G_Z"], sat), sat)
        v2 = fx.add_sat(vp, fx.mul_q(res, K["EST_H"], I["SH_Z_H_V"], sat), sat)
        a2 = fx.add_sat(a, fx.mul_q(res, K["EST_K"], I["SH_Z_K_A"], sat), sat)
        return z2, v2, a2

    def reference(self, r, r1, zd, sat):
        """Critically damped shaping filter (semi-implicit Euler), or the raw set-point."""
        I, K = self.I, self.K
        zdq = fx.sat32(zd << self.d.f("z"), sat)
        if I["SHAPING_STEP"]:
            return zdq, 0, 0
        r2 = fx.sub_sat(fx.mul_q(fx.sub_sat(zdq, r, sat), K["WN2"], I["SH_Z_WN2_A"], sat),
                        fx.mul_q(r1, K["TWO_WN"], I["SH_V_2WN_A"], sat), sat)
        r1n = fx.add_sat(r1, fx.mul_q(r2, K["DT"], I["SH_A_DT_V2"], sat), sat)
        rn = fx.add_sat(r, fx.mul_q(r1n, K["DT"], I["SH_V_DT_Z2"], sat), sat)
        return rn, r1n, r2


class FixedABC(FixedFrontEnd):
    """The ABC in fixed point (Python twin of the generated C)."""

    name = "ABC_fixed"

    def init(self) -> FState:
        I = self.I
        n, m = I["N_RULES"], I["N_IN"] * I["N_SETS"]
        return FState(0, 0, 0, 0, 0, 0, 0, 0, 0, (I["THETA0"],) * n, I["DM0"], 0, 0, 0, 0, 0, 0, 0, 0,
                      (0,) * m, 0, (0,) * n, 0, 0, 0, 0, I["PWM_NEUTRAL"], 0, 0, self.init_gains())

    def errors(self, z, v, a, r, r1, r2, sat):
        """e, e', e'' in the length unit."""
        I, K = self.I, self.K
        e = fx.mul_q(fx.sub_sat(z, r, sat), K["INV_L"], I["SH_DZ_E"], sat)
        e1 = fx.mul_q(fx.sub_sat(v, r1, sat), K["INV_L"], I["SH_DV_E1"], sat)
        e2 = fx.mul_q(fx.sub_sat(a, r2, sat), K["INV_L"], I["SH_DA_E2"], sat)
        return e, e1, e2

    def surface(self, e, e1, e2, sat):
        """Eq. (20)."""
        I, K = self.I, self.K
        t = fx.add_sat(fx.sat32(fx.shr_round(e2, I["SH_E2_S"]), sat), fx.mul_q(e1, K["TWO_LAM"], I["SH_E1_S"], sat), sat)
        return fx.add_sat(t, fx.mul_q(e, K["LAM2"], I["SH_E_S"], sat), sat)

    def saturation_s(self, s, sat):
        """sat(s/epsilon) in Q30 and eq. (21) s_eps."""
        I, K = self.I, self.K
        if s >= K["EPS_S"]:
            sv = 1 << 30
        elif s <= -K["EPS_S"]:
            sv = -(1 << 30)
        else:
            sv = fx.mul_q(s, K["INV_EPS"], I["SH_S_SAT"], sat)
        return sv, fx.sub_sat(s, fx.mul_q(sv, K["EPS"], I["SH_SAT_S"], sat), sat)

    def memberships(self, e, e1, sat):
        """Gaussian memberships of each input's sets (inputs clamped to the outer centres)."""
        I, K = self.I, self.K
        out = []
        for i in range(I["N_IN"]):
            x = e if I["IN_SRC"][i] == 0 else e1
            cen = I["CENTRES"][i]
            xc = _clamp(x, cen[0], cen[-1])
            for c in cen:
                dd = fx.mul_q(fx.sub_sat(xc, c, sat), K[f"INV_SIG{i}"], I[f"SH_X_D{i}"], sat)
                q = fx.sat32(fx.shr_round(dd * dd, I["SH_D_Q"]), sat)
                out.append(fx.interp_u(self.d.exp_table, I["EXP_N"], q, I["EXP_K"]))
        return tuple(out)

    def basis(self, mu, sat):
        """Eqs. (22)-(23): rule weights (product, first input outermost), then normalisation."""
        I = self.I
        ns = I["N_SETS"]
        w = [1 << self.d.f("mu")]
        first = True
        for i in range(I["N_IN"]):
            m = mu[i * ns:(i + 1) * ns]
            if first:
                w = list(m)
                first = False
            else:
                w = [fx.mul_q(a, b, I["SH_MU_MU"], sat) for a in w for b in m]
        total = fx.sat32(sum(w), sat)
        rec = fx.div_q(1 << 30, total, I["SH_REC"], sat)  # one division: 2^(30 + SH_REC) / sum
        return total, tuple(fx.mul_q(x, rec, I["SH_REC"], sat) for x in w)

    def control(self, theta, xi, dm, satv, sat):
        """Eq. (28) u_c0, eq. (31) translation, eq. (17) saturation, PWM."""
        I = self.I
        acc = 0
        for t, x in zip(theta, xi):
            acc += t * x
        fz = fx.sat32(fx.shr_round(acc, I["SH_FZ"]), sat)
        u_c0 = fx.sub_sat(fx.sub_sat(0, fz, sat), fx.mul_q(dm, satv, I["SH_DSAT"], sat), sat)
        if I["COMP"]:
            u_c = fx.add_sat(u_c0, I["U_R"] if u_c0 >= 0 else I["U_L"], sat)
        else:
            u_c = u_c0
        u = _clamp(u_c, I["U_CL"], I["U_CR"])
        pwm = I["PWM_NEUTRAL"] + _clamp(fx.shr_round(u, I["SH_U_PWM"]), I["PWM_LO_INC"], I["PWM_HI_INC"])
        return fz, u_c0, u_c, u, pwm

    def adapt(self, theta, xi, dm, s_eps, sat):
        """Eq. (29) step + projection onto the ball, eq. (30) D_m-hat step + clamp."""
        I, K = self.I, self.K
        ga = fx.mul_q(s_eps, K["DT_GAMMA"], I["SH_S_GA"], sat)
        th = [fx.add_sat(t, fx.mul_q(ga, x, I["SH_GA_XI"], sat), sat) for t, x in zip(theta, xi)]
        n2 = 0
        for t in th:
            tr = fx.shr_round(t, I["PROJ_SH"])
            n2 += tr * tr
        norm = fx.isqrt64(n2)
        projected = 0
        if norm > I["OM1_R"]:
            projected = 1
            scale = fx.div_q(I["OM1_R"], norm, 30, sat)  # omega1 / ||Theta||, Q30, one division
            th = [fx.mul_q(t, scale, 30, sat) for t in th]
        inc = fx.mul_q(abs(s_eps), K["DT_KAPPA"], I["SH_S_DK"], sat)
        dm2 = _clamp(fx.add_sat(dm, inc, sat), 0, I["OM2_Q"])
        return tuple(th), dm2, norm, projected

    def sliding(self, st, z_um: int, zd_um: int, sat):
        """The stages every ABC shares, in order: inputs, estimator and shaping, errors, eq. (20)
        surface, sat(s/epsilon) and eq. (21), memberships and the basis."""
        zm, zd, clamps, z, v, a, r, r1, r2 = self.front(st, z_um, zd_um, sat)
        e, e1, e2 = self.errors(z, v, a, r, r1, r2, sat)
        s = self.surface(e, e1, e2, sat)
        satv, s_eps = self.saturation_s(s, sat)
        mu = self.memberships(e, e1, sat)
        w_sum, xi = self.basis(mu, sat)
        return zm, zd, clamps, z, v, a, r, r1, r2, e, e1, e2, s, satv, s_eps, mu, w_sum, xi

    def step(self, st: FState, z_um: int, zd_um: int) -> FState:
        """One control period: depth and set-point in µm -> the whole new state."""
        self.use_gains(st.gains)
        sat = fx.SatCounter(st.sat_events)
        zm, zd, clamps, z, v, a, r, r1, r2, e, e1, e2, s, satv, s_eps, mu, w_sum, xi = self.sliding(st, z_um, zd_um, sat)
        fz, u_c0, u_c, u, pwm = self.control(st.theta, xi, st.dm, satv, sat)
        theta, dm, norm, projected = self.adapt(st.theta, xi, st.dm, s_eps, sat)
        return FState(1, sat.count, clamps, z, v, a, r, r1, r2, theta, dm, zm, zd, e, e1, e2, s, s_eps, satv,
                      mu, w_sum, xi, fz, u_c0, u_c, u, pwm, norm, projected, st.gains)


# ---------------------------------------------------------------------------------------------
# The extended ABC ([extensions]): the ABC's stages, then trim, increment form, leakage, box, clip
# ---------------------------------------------------------------------------------------------
XFState = _state_type("XFState", state_for("abcx"), "The fixed-point extended ABC state (fields from codegen/contract.py).")


class FixedABCX(FixedABC):
    """The extended ABC in fixed point (twin of abc_controller.c.j2 with ABC_EXT), docs/model.md."""

    name = "ABCX_fixed"

    def init(self) -> XFState:
        base = super().init().as_dict()
        return XFState(**base, b=0, e_prev=0, e1_prev=0, dl=0, clipped=0)

    def control_x(self, theta, xi, dm, satv, b, sat):
        """u_c0 = -b - Theta^T Xi - D sat(s/eps), clipped to the band's sides; translation, saturation."""
        I = self.I
        acc = 0
        for t, x in zip(theta, xi):
            acc += t * x
        fz = fx.sat32(fx.shr_round(acc, I["SH_FZ"]), sat)
        u_c0 = fx.sub_sat(fx.sub_sat(0, fz, sat), fx.mul_q(dm, satv, I["SH_DSAT"], sat), sat)
        if I["TRIM"]:
            u_c0 = fx.sub_sat(u_c0, fx.sat32(fx.shr_round(b, I["SH_B_U"]), sat), sat)
        clipped = 0
        if I["CLIP"]:
            c = _clamp(u_c0, I["CLIP_LO"], I["CLIP_HI"])
            clipped, u_c0 = int(c != u_c0), c
        if I["COMP"]:
            u_c = fx.add_sat(u_c0, I["U_R"] if u_c0 >= 0 else I["U_L"], sat)
        else:
            u_c = u_c0
        u = _clamp(u_c, I["U_CL"], I["U_CR"])
        pwm = I["PWM_NEUTRAL"] + _clamp(fx.shr_round(u, I["SH_U_PWM"]), I["PWM_LO_INC"], I["PWM_HI_INC"])
        return fz, u_c0, u_c, u, pwm, clipped

    def step_size(self, e, e1, ep, e1p, s_eps, satv, u_c0, sat):
        """The adaptation step dl: the increment of the integral of s_eps (increment form), or dt s_eps;
        antiwindup drops the lambda^2 e dt part while u_c0 sits at a clip limit that -e pushes further."""
        I, K = self.I, self.K
        if not I["INCR"]:
            return fx.mul_q(s_eps, K["DT_C"], I["SH_S_DT_DL"], sat)
        d1 = fx.sub_sat(fx.sat32(fx.shr_round(e1, I["SH_E1_DL"]), sat), fx.sat32(fx.shr_round(e1p, I["SH_E1_DL"]), sat), sat)
        d0 = fx.sub_sat(fx.mul_q(e, K["TWO_LAM"], I["SH_E_TL_DL"], sat), fx.mul_q(ep, K["TWO_LAM"], I["SH_E_TL_DL"], sat), sat)
        t = fx.add_sat(d1, d0, sat)
        hold = I["AW"] and ((u_c0 >= I["CLIP_HI"] and e < 0) or (u_c0 <= I["CLIP_LO"] and e > 0))
        if not hold:
            t = fx.add_sat(t, fx.mul_q(e, K["LAM2_DT"], I["SH_E_L2DT_DL"], sat), sat)
        return fx.sub_sat(t, fx.mul_q(satv, K["DT_EPS"], I["SH_SAT_DTE_DL"], sat), sat)

    def adapt_x(self, theta, xi, dm, b, dl, s_eps, sat):
        """Theta: leakage, step gamma dl Xi, projection (ball or box); b-hat: step and clamp; D_m-hat: eq. (30)."""
        I, K = self.I, self.K
        ga = fx.mul_q(dl, K["GAMMA"], I["SH_DL_GA"], sat)
        th = []
        for t, x in zip(theta, xi):
            if I["LEAK"]:
                t = fx.sub_sat(t, fx.mul_q(t, K["DT_SIGMA"], I["SH_TH_SIG"], sat), sat)
            th.append(fx.add_sat(t, fx.mul_q(ga, x, I["SH_GA_XI"], sat), sat))
        n2 = 0
        for t in th:
            tr = fx.shr_round(t, I["PROJ_SH"])
            n2 += tr * tr
        norm = fx.isqrt64(n2)
        projected = 0
        if I["BOX"]:
            box = [_clamp(t, -I["OM1_Q"], I["OM1_Q"]) for t in th]
            projected = int(box != th)
            th = box
        elif norm > I["OM1_R"]:
            projected = 1
            scale = fx.div_q(I["OM1_R"], norm, 30, sat)
            th = [fx.mul_q(t, scale, 30, sat) for t in th]
        if I["TRIM"]:
            b = _clamp(fx.add_sat(b, fx.mul_q(dl, K["TRIM_GAMMA"], I["SH_DL_B"], sat), sat), -I["OM0_Q"], I["OM0_Q"])
        inc = fx.mul_q(abs(s_eps), K["DT_KAPPA"], I["SH_S_DK"], sat)
        dm2 = _clamp(fx.add_sat(dm, inc, sat), 0, I["OM2_Q"])
        return tuple(th), dm2, b, norm, projected

    def step(self, st: XFState, z_um: int, zd_um: int) -> XFState:
        self.use_gains(st.gains)
        sat = fx.SatCounter(st.sat_events)
        zm, zd, clamps, z, v, a, r, r1, r2, e, e1, e2, s, satv, s_eps, mu, w_sum, xi = self.sliding(st, z_um, zd_um, sat)
        fz, u_c0, u_c, u, pwm, clipped = self.control_x(st.theta, xi, st.dm, satv, st.b, sat)
        ep, e1p = (st.e_prev, st.e1_prev) if st.started else (e, e1)
        dl = self.step_size(e, e1, ep, e1p, s_eps, satv, u_c0, sat)
        theta, dm, b, norm, projected = self.adapt_x(st.theta, xi, st.dm, st.b, dl, s_eps, sat)
        return XFState(1, sat.count, clamps, z, v, a, r, r1, r2, theta, dm, zm, zd, e, e1, e2, s, s_eps, satv,
                       mu, w_sum, xi, fz, u_c0, u_c, u, pwm, norm, projected, b, e, e1, dl, clipped, st.gains)


def as_fstate(d: dict) -> FState:
    """An FState from a dict of the same fields (sequences become tuples)."""
    return FState.from_values(d)


# ---------------------------------------------------------------------------------------------
# The PID (codegen/reference.py PID) on the same front end
# ---------------------------------------------------------------------------------------------
__all__ = ["FState", "FixedABC", "FixedABCX", "XFState", "FixedFrontEnd", "STATE_FIELDS", "as_fstate", "replace"]
