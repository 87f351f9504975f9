"""The seed paper's adaptive bounded controller (ABC), eqs. (17) and (20)-(31), and the extended ABC
of docs/model.md ("The extended ABC"): the paper's stages with a trim term, the increment form of the
adaptive laws, leakage, per-rule bounds, the command clipped to the band and an adapted feed-forward,
each a profile switch ([extensions]) resolved when the law is traced: every switch off is the
paper's law.  On the shared front end (estimator, set-point shaping).

Units: depths µm, rates µm/s, accelerations µm/s^2 (the front end); the errors e, e', e'' and the
sliding surface s in the profile's length unit ([units] length_unit_m: the unit the paper's gains
act on); commands, Theta-hat, D_m-hat and b-hat in µs.
"""
from __future__ import annotations

import math

import numpy as np

from codegen.law import LawError, clip, deadzone, exp_neg, maximum, project_ball, round_int, select, sqrt
from codegen.law.graph import TunableBoxError

from codegen.laws import front
from codegen.laws.abc_profile import SECTIONS, check_profile, settings  # noqa: F401  (the profile's sections)

NAME = "abc"
TITLE = "ABC"
NUMERICS = ("fixed", "f32")
PROFILE = "paper"
PROFILES = ("paper", "robust")   # the paper's law, and the extended ABC (its equation tables: docs/model.md)
#: DEBUG_FLOAT_ARRAY "ABCSTATE": the law's own values, in the places the application leaves
TELEMETRY = ("ABCSTATE", 1, ("s", "s_eps", "theta_norm_us", "d_m_us"))
FF_SCALE_MAX = 2.0      # the adapted feed-forward scale c-hat stays in [0, 2]


def _gain(L, name, key, pid, unit, doc):
    """A [gains] tunable: the profile's [tunable] box, else a factor 2 each way of its value."""
    return L.tunable(name, key, pid, unit, doc, positive=True, box=(lambda v: (0.5 * v, 2.0 * v)))


def set_sum_range(scaled_centres) -> tuple:
    """Bounds of one input's sum of memberships sum_j exp(-(y - c_j)^2) over y in [c_0, c_N] (y the input
    clamped to its outer centres and scaled by sqrt(1/2)/sigma, as the step has it): its values on a grid
    of spacing h, widened by the Lipschitz bound N sqrt(2) e^(-1/2) h / 2 of the sum (|d/dy exp(-d^2)| =
    |2 d| exp(-d^2) <= sqrt(2) e^(-1/2)), and by 1e-6 relative.  Sound for the exact sum, so a clip to it
    is a no-op in exact arithmetic; Wang's sum is the product of these per-input sums."""
    cs = list(scaled_centres)
    y = np.linspace(cs[0], cs[-1], 20_001)
    tot = np.exp(-(y[:, None] - np.asarray(cs)[None, :]) ** 2).sum(axis=1)
    slack = len(cs) * math.sqrt(2.0) * math.exp(-0.5) * (y[1] - y[0]) / 2.0
    return max(float(tot.min()) - slack, 0.0) * (1.0 - 1e-6), (float(tot.max()) + slack) * (1.0 + 1e-6)


def build(L, p):
    x = p.ext
    zm, zd = front.inputs(L, p)
    z, v, a = front.estimator(L, p, zm)
    r, r1, r2 = front.shaping(L, p, zd, zm)
    dt, Lu = p.dt, p.length_unit_m * 1e6          # the length unit in µm
    lam = _gain(L, "lambda", "gains.lambda", "ABC_LAMBDA", "1/s", "sliding-surface pole")
    gamma = _gain(L, "gamma", "gains.gamma", "ABC_GAMMA", "", "Theta-hat adaptation rate")
    kappa = _gain(L, "kappa", "gains.kappa", "ABC_KAPPA", "", "D_m-hat adaptation rate")
    eps = _gain(L, "epsilon", "gains.epsilon", "ABC_EPSILON", "L/s^2", "boundary layer width of s")
    om1 = L.param("omega1", "bounds.omega1", "µs", "||Theta-hat|| <= omega1 (eq. 29's projection)").val
    om2 = L.param("omega2", "bounds.omega2", "µs", "0 <= D_m-hat <= omega2 (eq. 30)").val
    th0 = L.param("theta_init", "initial.theta_us", "µs", "every component of Theta-hat(0)").val
    dm0 = L.param("dm_init", "initial.d_m_us", "µs", "D_m-hat(0)").val
    fzs = settings(p)
    n = fzs.n_rules
    if fzs.sets < 2:
        raise LawError("[fuzzy] sets must be >= 2; raise it")
    box = x["projection"] == "box"
    theta = [L.state(f"theta{i}", th0, bound=(-om1, om1), unit="µs", doc=f"Theta-hat, rule {i}") for i in range(n)]
    dm = L.state("dm", dm0, bound=(0.0, om2), unit="µs", doc="D_m-hat, the adapted bound of the residual")
    with L.eq("20", "e = z-hat - r in length units and its derivatives; s = e'' + 2 lambda e' + lambda^2 e"):
        e = L.let("e", (z - r) / Lu, "L", "tracking error e")
        e1 = L.let("e1", (v - r1) / Lu, "L/s", "its rate e'")
        e2 = L.let("e2", (a - r2) / Lu, "L/s^2", "its acceleration e''")
        s = L.let("s", e2 + (2.0 * lam) * e1 + (lam * lam) * e, "L/s^2", "sliding surface")
    with L.eq("21", "s_eps = s - epsilon sat(s/epsilon): 0 inside the boundary layer"):
        # s clipped first at the largest epsilon the box allows (the same sat: past it |s|/epsilon >= 1), so
        # that s/epsilon has the range [-eps_hi/eps_lo, eps_hi/eps_lo] and its format keeps the bits
        eps_hi = L.decls["epsilon"].box[1]
        sv = L.let("satv", clip(clip(s, -eps_hi, eps_hi) / eps, -1.0, 1.0), "", "sat(s/epsilon)")
        s_eps = L.let("s_eps", s - eps * sv, "L/s^2", "tuning error")
    ins = {"e": e, "de": e1}
    cen = [[c / p.length_unit_m for c in row] for row in fzs.centres]
    wid = [w / p.length_unit_m for w in fzs.widths]
    mus, sums = [], []
    with L.eq("22", "Gaussian memberships exp(-((x - c)/sigma)^2 / 2), x clamped to the outer centres"):
        for name, cs, w in zip(fzs.inputs, cen, wid):
            k = math.sqrt(0.5) / w                          # exp(-d^2) = exp(-((x - c)/sigma)^2 / 2)
            y = clip(ins[name], cs[0], cs[-1]) * k
            row = []
            for c in cs:
                d = y - c * k
                row.append(exp_neg(d * d))
            mus.append(row)
            sums.append(set_sum_range(c * k for c in cs))
    with L.eq("23", "Wang's normalised basis xi_l = prod_i mu_i / sum over the rules (first input outermost)"):
        ws = [1.0]
        for k, row in enumerate(mus):
            ws = list(row) if k == 0 else [wa * mb for wa in ws for mb in row]
        # xi_l = w_l rec is not formed: the approximator and eq. (29) take rec once (the same in exact
        # arithmetic).  The sum over the rules of prod_i mu_i is prod_i (the sum over input i's sets), each
        # held in its proven range (set_sum_range: a no-op in exact arithmetic, a tight range for the
        # analysis), so the divisor is away from 0
        w_sum, floor = None, 1.0
        for row, (lo, hi) in zip(mus, sums):
            t = row[0]
            for m in row[1:]:
                t = t + m
            t = clip(t, lo, hi)
            floor *= lo
            w_sum = t if w_sum is None else w_sum * t
        if floor <= 0.0:
            raise LawError("[fuzzy] widths too narrow for the centres: a point between two centres has no "
                           "membership; widen them")
        rec = L.let("w_rec", 1.0 / maximum(w_sum, floor), "", "1 / the sum of the rule weights")
    with L.eq("24", "the approximator Theta-hat^T Xi = (sum_l theta_l w_l) / sum_l w_l"):
        tw = theta[0] * ws[0]
        for t, wl in zip(theta[1:], ws[1:]):
            tw = tw + t * wl
        fz = L.let("fz", rec * tw, "µs", "Theta-hat^T Xi")
    trim, tuned = x["trim"], p.raw.get("tunable") or {}
    if trim or "trim_gamma" in tuned:      # a [tunable] box for it is kept (in force when trim is on)
        tg = L.tunable("trim_gamma", "extensions.trim_gamma", "ABC_TRIM_GAMMA", "", "trim b-hat rate",
                       box=(lambda v: (0.5 * v, 2.0 * v)))
    if trim:
        om0 = L.param("omega0", "extensions.omega0_us", "µs", "|b-hat| <= omega0").val
        b = L.state("b", 0.0, bound=(-om0, om0), unit="µs", doc="trim b-hat (the hover command)")
    ff = x["feedforward"]
    if ff:
        mass = L.param("ff_mass", "extensions.ff_mass_kg", "kg").val
        damp = L.param("ff_damping", "extensions.ff_damping_n_s_per_m", "N s/m").val
        fgain = L.param("ff_gain", "extensions.ff_gain_n_per_us", "N/µs").val
        c_ff = L.state("c_ff", 1.0, bound=(0.0, FF_SCALE_MAX), unit="", doc="adapted scale of the feed-forward model")
    clip_lo, clip_hi = -(p.u_l - p.u_cl), p.u_cr - p.u_r
    with L.eq("28", "u_c0 = -Theta-hat^T Xi - D_m-hat sat(s/epsilon) (typo sat(s/s) read as sat(s/epsilon))"):
        u0 = -fz - dm * sv
        if trim:
            u0 = -b - fz - dm * sv
        if ff:
            phi = L.let("phi", (mass * 1e-6 / fgain) * r2 + (damp * 1e-6 / fgain) * r1, "µs", "feed-forward model")
            u0 = u0 + c_ff * phi
        if x["clip_command"]:
            u0 = clip(u0, clip_lo, clip_hi)
        u_c0 = L.let("u_c0", u0, "µs", "command before the dead-zone translation")
    with L.eq("31", "dead-zone translation: u_c0 + u_r for u_c0 >= 0, u_c0 + u_l below"):
        u_c = L.let("u_c", deadzone(u_c0, p.u_l, p.u_r) if p.deadzone_compensation else u_c0, "µs")
    with L.eq("17", "saturation to [u_cl, u_cr]; the PWM pulse in whole µs"):
        u = L.let("u", clip(u_c, p.u_cl, p.u_cr), "µs", "after saturation")
        L.let("pwm", p.neutral_us + clip(round_int(u), math.ceil(p.u_cl), math.floor(p.u_cr)), "µs", "PWM pulse")
    if p.extended or ff:
        step = _step_ext(L, p, e, e1, sv, s_eps, u_c0, lam, eps, clip_lo, clip_hi)
        with L.eq("29", "Theta-hat += gamma dl Xi - dt sigma Theta-hat, then the projection (ball or box)"):
            ga = (gamma * step) * rec
            if x["leakage_per_s"] > 0 or "leakage_per_s" in tuned:
                leak = L.tunable("leakage_per_s", "extensions.leakage_per_s", "ABC_LEAKAGE", "1/s",
                                 "Theta-hat leakage (sigma-modification)", box=(lambda v: (0.0, 2.0 * v)))
                if L.decls["leakage_per_s"].box[1] >= 1.0:
                    raise TunableBoxError(f"[tunable] leakage_per_s high end must be below 1/s (got "
                                          f"{L.decls['leakage_per_s'].box[1]:g}); lower it")
                pre = [t - (dt * leak) * t + ga * wl for t, wl in zip(theta, ws)]
            else:
                pre = [t + ga * wl for t, wl in zip(theta, ws)]
    else:
        with L.eq("29", "Theta-hat += dt gamma s_eps Xi, then projected back onto ||Theta-hat|| <= omega1"):
            ga = ((dt * gamma) * s_eps) * rec
            pre = [t + ga * wl for t, wl in zip(theta, ws)]
    with L.eq("29", "the projection"):
        if box:
            new = [clip(t, -om1, om1) for t in pre]
            n2 = new[0] * new[0]
            for t in new[1:]:
                n2 = n2 + t * t
            norm = sqrt(n2)
        else:
            new, norm = project_ball(pre, om1, norm=True)
        for t, tn in zip(theta, new):
            L.next(t, tn)
        norm = L.let("theta_norm", norm, "µs", "||Theta-hat|| after the step")
    with L.eq("30", "D_m-hat += dt kappa |s_eps|, held in [0, omega2]"):
        L.next(dm, clip(dm + (dt * kappa) * abs(s_eps), 0.0, om2))
    if trim:
        with L.eq("X3", "b-hat += trim_gamma dl, held in [-omega0, omega0]"):
            L.next(b, clip(b + tg * step, -om0, om0))
    if ff:
        fgam = L.param("ff_adapt_gamma", "extensions.ff_adapt_gamma", "", default=0.0).val
        with L.eq("X4", "c-hat -= ff_adapt_gamma phi dl, held in [0, 2] (a gradient step, as Theta-hat's)"):
            L.next(c_ff, clip(c_ff - (fgam * phi) * step, 0.0, FF_SCALE_MAX))
    L.telemetry_value("s", s)
    L.telemetry_value("s_eps", s_eps)
    L.telemetry_value("theta_norm_us", norm)
    L.telemetry_value("d_m_us", dm)
    L.report("e", e)
    L.report("e1", e1)
    L.report("e2", e2)
    L.report("s", s)
    L.report("s_eps", s_eps)
    L.report("u_c0", u_c0)
    L.report("norm", norm)
    L.report("dm", dm)
    L.report("z", z, 1e-6)
    L.report("r", r, 1e-6)


def _step_ext(L, p, e, e1, sv, s_eps, u_c0, lam, eps, clip_lo, clip_hi):
    """The adaptation step dl: dt s_eps, or ([extensions] adaptation = "increment") the increment over
    one period of the integral of s_eps, from the increments of e' and e (no integration of e'');
    antiwindup drops the lambda^2 e dt part while u_c0 sits at a clip limit that -e pushes further."""
    x, dt = p.ext, p.dt
    if x["adaptation"] != "increment":
        with L.eq("X1", "dl = dt s_eps"):
            return L.let("dl", dt * s_eps, "L/s", "adaptation step")
    e_p = L.state("e_prev", 0.0, unit="L", doc="e of the previous step")
    e1_p = L.state("e1_prev", 0.0, unit="L/s", doc="e' of the previous step")
    with L.eq("X1", "dl = (e' - e'_prev) + 2 lambda (e - e_prev) + lambda^2 dt e - dt epsilon sat(s/epsilon)"):
        ep = select(L.started, e_p, e)
        e1p = select(L.started, e1_p, e1)
        t = (e1 - e1p) + (2.0 * lam) * (e - ep)
        full = t + ((lam * lam) * dt) * e
        if x["antiwindup"]:
            hold = ((u_c0 >= clip_hi) & (e < 0.0)) | ((u_c0 <= clip_lo) & (e > 0.0))
            full = select(hold, t, full)
        dl = L.let("dl", full - (dt * eps) * sv, "L/s", "adaptation step")
    L.next(e_p, e)
    L.next(e1_p, e1)
    return dl

