"""The fit: the heave equation's parameters from a calibration record (time, depth, PWM).

Model (host/plant.py): M w' = T(v, t) - d_l w - d_q w|w| - B + d(t), v' = (u - v)/tau,
T(v, t) = g_r (1 + e_r(t)) (v - u_r) for v > u_r, g_l (1 + e_l(t)) (v - u_l) for v < u_l, else 0;
M = m + m_a known.  d(t) = a cos(2 pi t / P) + b sin(2 pi t / P) + s(t): a periodic disturbance
of unknown amplitude, phase and period P, and a slowly varying zero-mean bias s(t) (cosines down
to BIAS_PERIOD_S); e_l, e_r the slopes' slow zero-mean variation (cosines down to SLOPE_PERIOD_S,
with a ridge prior), so g_l, g_r are the slopes' means over the record.

Method (equation error, with one smoothing kernel on both sides):
1. A Gaussian kernel h (sigma `SIGMA_S`) and its first and second derivatives give the smoothed
   velocity w_f = z * h' and acceleration a_f = z * h'' of the measured depth, so the sensor noise
   is averaged over about 2 sigma; the same h smooths the right-hand side's terms (T(v) * h, ...),
   so the smoothing's lag and blur are the same on both sides and cancel (exactly for the linear
   terms; w|w| uses a lightly smoothed velocity w^ with its second-order correction
   w|w| = w^|w^| - s^2 |w^| w^'').
2. For fixed (u_l, u_r, tau, P) the equation is linear in the rest: least squares (the damping
   kept >= 0, the slopes' variation with a ridge penalty).  v follows u through the lag tau
   (exact for the zero-order hold).
3. The dead-zone edges, tau and P are found by 1-D searches of that least-squares cost (a profile
   likelihood), each in turn until they stop moving: the edges on a coarse then a fine grid, tau
   on a grid then by golden section, P on a frequency grid (a quarter of the record's resolution
   apart) then by golden section.
4. Confidence intervals (95 %): a delete-one-block jackknife over the record's segments (JACK_BLOCKS
   contiguous stretches of equal length): the whole fit (edges, tau, P and the linear part) is
   redone without each block in turn, from the full fit's values; the spread of those fits, with
   Student's t for JACK_BLOCKS - 1 degrees of freedom, gives each parameter's interval.  A slope's
   interval adds, in quadrature, the part of its drift a run cannot see (DRIFT_KAPPA x the fitted
   variation's RMS over the run).
5. Refused (NotIdentifiable, naming the plant file's field): an edge or a slope whose interval is
   wider than its value, and the records that cannot identify a side, the buoyancy or the damping.
The rows where the vehicle rests at the surface (depth < SURFACE_M) are left out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from codegen.errors import AbcDepthError

SIGMA_S = 0.8          # smoothing kernel's sigma, s
SIGMA_W_S = 0.3        # the lightly smoothed velocity in w|w|, s
KERNEL_HALF = 5.0      # the kernels reach this many sigma either side (3.5 biased the slopes by about +1 %: the cut tails)
SURFACE_M = 0.05       # rows shallower than this (and a kernel width around them) are left out
MIN_SIDE_S = 2.0       # at least this long beyond each dead-zone edge, and inside the dead-zone, s
SEARCH_SIDE_S = 5.0    # an edge is searched only where at least this much of the record's commands lie beyond it
TAU_GRID = tuple(float(x) for x in np.geomspace(0.02, 0.6, 18))
BIAS_PERIOD_S = 90.0   # the slowly varying bias: cosines down to this period, s (0: none)
SLOPE_PERIOD_S = 40.0  # the slopes' slow variation: cosines down to this period, s (0: constant slopes)
SLOPE_PRIOR = 0.1      # the ridge prior: standard deviation of each variation coefficient, relative to the slope
PERIODIC = True        # the periodic disturbance term (unknown period, amplitude and phase)
PER_MIN_S = 5.0        # its period is searched in [PER_MIN_S, the record's length]
LAG_BLOCK = 64         # the lag's block length (samples)
MAX_ROUNDS = 8         # rounds of the 1-D searches at most
JACK_BLOCKS = 10       # the jackknife's segments
#: a run sees only part of a slow variation of the slopes: the spread of the variation's mean over the run
#: around its long-run mean, relative to the variation's RMS seen in the run, for a random-phase sinusoid
#: whose period lies between half and twice the run (computed: docs/calibration.md, "Confidence intervals")
DRIFT_KAPPA = 0.38
#: Student's t, 97.5 % quantile, for K - 1 degrees of freedom, by the number of jackknife fits K
JACK_T95 = {k: v for k, v in zip(range(2, 21), (12.71, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
                                                2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093))}
NAMES = ("g_r", "g_l", "d_l", "d_q", "B", "u_r", "u_l", "tau")
#: the parameters' names in the plant file, for the refusals
FIELDS = {"u_l": "deadzone_us[0] (reverse edge)", "u_r": "deadzone_us[1] (forward edge)",
          "g_l": "gain_n_per_us[0] (reverse slope)", "g_r": "gain_n_per_us[1] (forward slope)"}


class NotIdentifiable(AbcDepthError):
    """The record cannot identify a parameter; the message names it and says why."""


@dataclass
class Fit:
    """Fitted parameters (SI, µs) with standard deviations, 95 % intervals and the data to plot."""

    u_l: float
    u_r: float
    g_l: float
    g_r: float
    B: float
    d_l: float
    d_q: float
    tau: float
    tau_identified: bool
    mass_total: float
    std: dict
    rms_residual_n: float
    n_rows: int
    duration_s: float
    series: dict = field(default_factory=dict, repr=False)   # t, a_f * M, model force, residual
    ci: dict = field(default_factory=dict)                   # name -> (lo, hi), 95 %
    disturbance: dict = field(default_factory=dict)          # the fitted disturbance: period, amplitude, bias peak

    def value(self, name: str) -> float:
        return float(getattr(self, name))

    def as_json(self) -> dict:
        s, c = self.std, self.ci
        pair = lambda a, b: [list(c[a]), list(c[b])]  # noqa: E731
        return {"deadzone_us": [self.u_l, self.u_r], "gain_n_per_us": [self.g_l, self.g_r], "net_buoyancy_n": self.B,
                "linear_damping_n_s_per_m": self.d_l, "quadratic_damping_n_s2_per_m2": self.d_q,
                "time_constant_s": self.tau, "time_constant_identified": self.tau_identified,
                "mass_total_kg_assumed": self.mass_total, "duration_s": self.duration_s,
                "rms_residual_n": self.rms_residual_n,
                "stddev": {"deadzone_us": [s["u_l"], s["u_r"]], "gain_n_per_us": [s["g_l"], s["g_r"]],
                           "net_buoyancy_n": s["B"], "linear_damping_n_s_per_m": s["d_l"],
                           "quadratic_damping_n_s2_per_m2": s["d_q"],
                           "time_constant_s": s["tau"] if self.tau_identified else None},
                "ci95": {"deadzone_us": pair("u_l", "u_r"), "gain_n_per_us": pair("g_l", "g_r"),
                         "net_buoyancy_n": list(c["B"]), "linear_damping_n_s_per_m": list(c["d_l"]),
                         "quadratic_damping_n_s2_per_m2": list(c["d_q"]),
                         "time_constant_s": list(c["tau"]) if self.tau_identified else None,
                         "method": f"delete-one-block jackknife over {len(self.series.get('jackknife', [])) or JACK_BLOCKS} "
                                   "segments of the record, Student's t; the slopes' with, in quadrature, the part of "
                                   "their drift a run cannot see"},
                "disturbance": self.disturbance}


def _kernels(dt: float, sigma: float):
    x = np.arange(-math.ceil(KERNEL_HALF * sigma / dt), math.ceil(KERNEL_HALF * sigma / dt) + 1) * dt
    g = np.exp(-0.5 * (x / sigma) ** 2)
    h0 = g / g.sum()
    h1 = -x / sigma ** 2 * h0
    h1 *= -1.0 / np.sum(h1 * x)                 # (t * h1) = 1
    h2 = (x ** 2 / sigma ** 4 - 1.0 / sigma ** 2) * h0
    h2 -= h0 * h2.sum()                         # (1 * h2) = 0
    h2 *= 2.0 / np.sum(h2 * x ** 2)             # (t^2 * h2) = 2
    return h0, h1, h2


def _conv(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    return np.convolve(x, h, mode="valid")


def lag(u: np.ndarray, dt: float, tau: float, v0: float = 0.0) -> np.ndarray:
    """Thruster state v at each sample for the command u held over each period (exact first-order lag):
    v[k+1] = a v[k] + (1 - a) u[k], a = exp(-dt / tau); in blocks of LAG_BLOCK samples, each block a
    matrix product and the state carried from block to block."""
    a = math.exp(-dt / tau)
    u = np.asarray(u, dtype=float)
    n, L = len(u), LAG_BLOCK
    nb = -(-n // L)
    U = np.zeros(nb * L)
    U[:n] = u
    U = U.reshape(nb, L)
    j = np.arange(L)
    # within a block: v[i] (before u[i]) = a^i v_start + (1 - a) sum_{m < i} a^(i - 1 - m) u[m]
    E = np.where(j[:, None] > j[None, :], a ** np.maximum(j[:, None] - 1 - j[None, :], 0), 0.0) * (1.0 - a)
    inner = U @ E.T
    carry = (U @ ((1.0 - a) * a ** (L - 1 - j))).tolist()       # each block's own part of the next start
    starts, x, aL = [], v0, a ** L
    for c in carry:
        starts.append(x)
        x = aL * x + c
    out = inner + np.asarray(starts)[:, None] * (a ** j)[None, :]
    return out.reshape(-1)[:n]


def slow_basis(t: np.ndarray, shortest_period_s: float) -> np.ndarray:
    """Zero-mean slow functions of time: cos(pi k x), x = (t - t0)/T in [0, 1], periods 2T/k >= shortest_period_s."""
    x = (t - t[0]) / max(t[-1] - t[0], 1e-9)
    k_max = int(2.0 * (t[-1] - t[0]) / shortest_period_s) if shortest_period_s > 0 else 0
    cols = [np.cos(math.pi * k * x) for k in range(1, k_max + 1)]
    B = np.column_stack(cols) if cols else np.zeros((len(t), 0))
    return B - B.mean(axis=0)


class _Problem:
    """The regression of one record.  Parameter order: g_r, g_l, d_l, d_q, B, the periodic pair
    (cos, sin), the slow bias, then the forward and the reverse slope's variation.  The columns
    that do not depend on (u_l, u_r, tau) are built once per period, with their normal equations
    per jackknife block, so that a candidate costs the thrust columns' products only."""

    def __init__(self, t, z, u, mass_total):
        dt = float(np.median(np.diff(t)))
        self.dt, self.u, self.M = dt, u, mass_total
        self.h0, h1, h2 = _kernels(dt, SIGMA_S)
        self.half = len(self.h0) // 2
        _, h1w, _ = _kernels(dt, SIGMA_W_S)
        w_hat = np.convolve(z, h1w, mode="same")
        q = w_hat * np.abs(w_hat) - SIGMA_W_S ** 2 * np.abs(w_hat) * np.gradient(np.gradient(w_hat, dt), dt)
        sl = slice(self.half, len(z) - self.half)
        self.t_all = t
        self.t = t[sl]
        self.y = mass_total * _conv(z, h2)                     # M a_f, N
        self.wf = _conv(z, h1)
        self.qf = _conv(q, self.h0)
        shallow = _conv((z < SURFACE_M).astype(float), np.ones(len(self.h0))) > 0
        self.keep = ~shallow
        self.yk = self.y[self.keep]
        tk = self.t[self.keep]
        self.phi_d = slow_basis(self.t, BIAS_PERIOD_S)       # the slow bias
        self.phi_g = slow_basis(self.t, SLOPE_PERIOD_S)[self.keep]   # the slopes' slow variation
        self.nd, self.ng = self.phi_d.shape[1], self.phi_g.shape[1]
        # jackknife blocks: contiguous stretches of equal duration over the kept rows
        edges = np.linspace(tk[0], tk[-1] + 1e-9, JACK_BLOCKS + 1)
        self.blocks = [slice(int(a), int(b)) for a, b in zip(np.searchsorted(tk, edges[:-1]),
                                                              np.searchsorted(tk, edges[1:]))]
        self.ridge = np.zeros(7 + self.nd + 2 * self.ng)
        self._v = {}
        self.set_period(None)

    @property
    def duration(self) -> float:
        return float(self.t_all[-1] - self.t_all[0])

    @property
    def n_par(self) -> int:
        return 7 + self.nd + 2 * self.ng

    def set_period(self, period_s: float | None) -> None:
        """The periodic disturbance's period (None: no periodic term)."""
        self.period = period_s
        if period_s is None:
            per = np.zeros((len(self.t), 2))
        else:
            w = 2.0 * math.pi / period_s
            per = np.column_stack([_conv(np.cos(w * self.t_all), self.h0), _conv(np.sin(w * self.t_all), self.h0)])
        F = np.column_stack([-self.wf, -self.qf, -np.ones_like(self.wf), per, self.phi_d])[self.keep]
        y = self.yk
        self.F = F
        self.FF, self.Fy, self.yy = F.T @ F, F.T @ y, float(y @ y)
        self.FFb = [(F[s].T @ F[s], F[s].T @ y[s], float(y[s] @ y[s])) for s in self.blocks]

    def v(self, tau: float) -> np.ndarray:
        if tau not in self._v:
            if len(self._v) > 64:
                self._v.clear()
            self._v[tau] = lag(self.u, self.dt, tau)
        return self._v[tau]

    def thrust(self, u_l, u_r, tau):
        """The thrust columns (rows kept): g_r's, g_l's, then their variations'."""
        v = self.v(tau)
        rr = _conv(np.maximum(v - u_r, 0.0), self.h0)[self.keep]
        rl = _conv(np.minimum(v - u_l, 0.0), self.h0)[self.keep]
        return np.column_stack([rr, rl, rr[:, None] * self.phi_g, rl[:, None] * self.phi_g])

    def columns(self, u_l, u_r, tau):
        """X (rows kept) in the parameter order, and y."""
        T = self.thrust(u_l, u_r, tau)
        return np.column_stack([T[:, :2], self.F, T[:, 2:]]), self.yk

    def normal(self, u_l, u_r, tau, drop: int | None = None):
        """The normal equations (A, b, y'y) in the parameter order, without block `drop`."""
        T = self.thrust(u_l, u_r, tau)
        F, y = self.F, self.yk
        TT, TF, Ty = T.T @ T, T.T @ F, T.T @ y
        FF, Fy, yy = self.FF, self.Fy, self.yy
        if drop is not None:
            s = self.blocks[drop]
            Ts = T[s]
            TT, TF, Ty = TT - Ts.T @ Ts, TF - Ts.T @ F[s], Ty - Ts.T @ y[s]
            fb = self.FFb[drop]
            FF, Fy, yy = FF - fb[0], Fy - fb[1], yy - fb[2]
        A = np.block([[TT, TF], [TF.T, FF]])
        b = np.concatenate([Ty, Fy])
        nt = T.shape[1]
        order = [0, 1] + list(range(nt, nt + F.shape[1])) + list(range(2, nt))
        return A[np.ix_(order, order)], b[order], yy

    def solve(self, u_l, u_r, tau, drop: int | None = None):
        """(penalised residual sum of squares, theta) for the candidate; the damping kept >= 0."""
        A, b, yy = self.normal(u_l, u_r, tau, drop)
        return _solve(A + np.diag(self.ridge), b, yy, self.ridge)

    def cost(self, u_l, u_r, tau, drop: int | None = None) -> float:
        rss, th = self.solve(u_l, u_r, tau, drop)
        return rss if th[0] > 0 and th[1] > 0 else math.inf    # a slope must be positive

    def residual(self, u_l, u_r, tau, theta):
        X, y = self.columns(u_l, u_r, tau)
        return y - X @ theta

    def set_ridge(self, g_r: float, g_l: float, resid: np.ndarray) -> None:
        """The slopes' variation prior as a ridge penalty: sigma_lr^2 / (SLOPE_PRIOR g)^2, sigma_lr^2 the
        residuals' long-run variance (Bartlett, over the smoothing's correlation length)."""
        lrv = _long_run_variance(resid, int(round(6.0 * SIGMA_S / self.dt)))
        r = np.zeros(self.n_par)
        if SLOPE_PRIOR > 0 and self.ng:
            o = 7 + self.nd
            r[o:o + self.ng] = lrv / (SLOPE_PRIOR * abs(g_r)) ** 2
            r[o + self.ng:] = lrv / (SLOPE_PRIOR * abs(g_l)) ** 2
        self.ridge = r


def _long_run_variance(r: np.ndarray, L: int) -> float:
    r = r - r.mean()
    v = float(r @ r) / len(r)
    for k in range(1, L + 1):
        v += 2.0 * (1.0 - k / (L + 1)) * float(r[k:] @ r[:-k]) / len(r)
    return max(v, 1e-12)


def _solve(A: np.ndarray, b: np.ndarray, yy: float, ridge: np.ndarray):
    """Minimise |y - X theta|^2 + theta' diag(ridge) theta from the normal equations (A includes the
    ridge), damping (2, 3) kept >= 0: refit without a negative one."""
    free = list(range(len(b)))
    theta = _lsq(A, b, free)
    for j in (2, 3):
        if theta[j] < 0:
            free.remove(j)
            theta = _lsq(A, b, free)
    Ad = A - np.diag(ridge)
    rss = yy - 2.0 * float(theta @ b) + float(theta @ Ad @ theta) + float(theta @ (ridge * theta))
    return max(rss, 0.0), theta


def _lsq(A: np.ndarray, b: np.ndarray, free: list[int]) -> np.ndarray:
    """The normal equations on the `free` parameters (the others 0), column-scaled."""
    As, bs = A[np.ix_(free, free)], b[free]
    sc = np.sqrt(np.abs(np.diag(As)))
    sc[sc == 0] = 1.0
    x = np.linalg.lstsq(As / np.outer(sc, sc), bs / sc, rcond=1e-12)[0] / sc
    theta = np.zeros(len(b))
    theta[free] = x
    return theta


def _search(f, lo, hi, step):
    """argmin of f over a grid of [lo, hi] with `step`, then a finer grid around the best point, then the
    vertex of the parabola through the best fine point and its neighbours (kept if it is lower)."""
    best = None
    for s in (step, step / 8.0):
        xs = np.arange(lo, hi + 1e-9, s) if best is None else np.arange(max(lo, best - s * 8), min(hi, best + s * 8) + 1e-9, s)
        vals = [f(x) for x in xs]
        i = int(np.argmin(vals))
        best = float(xs[i])
    if 0 < i < len(xs) - 1 and all(math.isfinite(vals[j]) for j in (i - 1, i, i + 1)):
        a, b, c = vals[i - 1], vals[i], vals[i + 1]
        den = a - 2.0 * b + c
        if den > 0:
            x = best + 0.5 * s * (a - c) / den
            if f(x) < b:
                best = float(x)
    return best


def _golden(f, a, b, n=12):
    """argmin of a unimodal f on [a, b] (golden section, n steps)."""
    for _ in range(n):
        m1, m2 = a + 0.382 * (b - a), a + 0.618 * (b - a)
        if f(m1) < f(m2):
            b = m2
        else:
            a = m1
    return 0.5 * (a + b)


def _period_search(P: _Problem, u_l, u_r, tau, around: float | None = None, drop: int | None = None) -> float:
    """The periodic term's period: the least-squares cost over a grid of frequencies (a quarter of the
    record's resolution apart), then golden section between the best one's neighbours; `around`
    (a period) searches only near it.  Leaves P set to the period found."""
    T = P.duration
    f_lo, f_hi = 1.0 / T, 1.0 / PER_MIN_S
    df = 1.0 / (4.0 * T)
    fs = np.arange(f_lo, f_hi + 1e-12, df) if around is None else np.clip(1.0 / around + df * np.arange(-2, 3), f_lo, f_hi)

    def c(f):
        P.set_period(1.0 / f)
        return P.cost(u_l, u_r, tau, drop)

    vals = [c(f) for f in fs]
    i = int(np.argmin(vals))
    f = _golden(c, fs[max(0, i - 1)], fs[min(len(fs) - 1, i + 1)], 10)
    P.set_period(1.0 / f)
    return 1.0 / f


def _tau_refine(cost, tau):
    """tau between the grid's neighbours of `tau` (golden section on log tau)."""
    lo = max(TAU_GRID[0], tau / (TAU_GRID[1] / TAU_GRID[0]))
    hi = min(TAU_GRID[-1], tau * (TAU_GRID[1] / TAU_GRID[0]))
    return math.exp(_golden(lambda x: cost(math.exp(x)), math.log(lo), math.log(hi)))


def _descend(P: _Problem, start, ul_range, ur_range, drop=None, local=False):
    """The 1-D searches in turn (u_r, u_l, tau, the period) until nothing moves; from `start`.
    local: narrower edge ranges around the start (the jackknife's refits)."""
    u_l, u_r, tau, period = start
    if period is not None:
        P.set_period(period)
    for rnd in range(MAX_ROUNDS):
        before = (u_l, u_r, tau, period)
        coarse = 1.0 if (rnd == 0 and not local) else 0.5
        lo, hi = ur_range if not local else (max(ur_range[0], u_r - 4.0), min(ur_range[1], u_r + 4.0))
        u_r = _search(lambda x: P.cost(u_l, x, tau, drop), lo, hi, coarse)
        lo, hi = ul_range if not local else (max(ul_range[0], u_l - 4.0), min(ul_range[1], u_l + 4.0))
        u_l = _search(lambda x: P.cost(x, u_r, tau, drop), lo, hi, coarse)
        if local:
            tau = _tau_refine(lambda x: P.cost(u_l, u_r, x, drop), tau)
        else:
            tau = min(TAU_GRID, key=lambda x: P.cost(u_l, u_r, x, drop))
        if PERIODIC:
            period = _period_search(P, u_l, u_r, tau, around=period if (rnd >= 1 or local) else None, drop=drop)
        moved = (abs(before[0] - u_l) >= 0.1 or abs(before[1] - u_r) >= 0.1 or abs(math.log(before[2] / tau)) >= 0.01
                 or (period is not None and (before[3] is None or abs(before[3] / period - 1) >= 0.01)))
        if rnd >= 1 and not moved:
            break
    if not local:
        tau = _tau_refine(lambda x: P.cost(u_l, u_r, x, drop), tau)
    return u_l, u_r, tau, period


def fit_record(t, depth, u, mass_total: float, band: tuple[float, float], prior: tuple[float, float] = (-40.0, 7.0),
               tau_prior: float = 0.1, intervals: bool = True) -> Fit:
    """Fit the heave model to one record; raise NotIdentifiable naming a parameter the record cannot give.

    intervals: also the jackknife's 95 % intervals (JACK_BLOCKS more fits, each started from this one)."""
    t, z, u = (np.asarray(a, dtype=float) for a in (t, depth, u))
    if len(t) < 3 or t[-1] - t[0] < 30.0:
        raise NotIdentifiable(f"the record is {t[-1] - t[0] if len(t) else 0:.1f} s long; the fit needs at least 30 s "
                              "(record the whole procedure)")
    d = np.diff(t)
    if np.any(d <= 0) or np.max(np.abs(d - np.median(d))) > 0.2 * np.median(d):
        raise NotIdentifiable("time_s is not evenly spaced at the control rate; give one row per control period")
    P = _Problem(t, z, u, mass_total)
    umax, umin = float(np.max(u)), float(np.min(u))
    # edges: search inside the commanded range, leaving SEARCH_SIDE_S of commands beyond each
    m = int(math.ceil(SEARCH_SIDE_S / P.dt))
    su = np.sort(u)
    ur_hi, ul_lo = min(umax - 1.0, float(su[-m]) - 0.5), max(umin + 1.0, float(su[m]) + 0.5)
    if ur_hi <= 0.5:
        raise NotIdentifiable(f"deadzone_us[1] and gain_n_per_us[1] (forward): the record never commanded past "
                              f"{umax:+.1f} µs, so the thruster never left the dead-zone forward")
    if ul_lo >= -0.5:
        raise NotIdentifiable(f"deadzone_us[0] and gain_n_per_us[0] (reverse): the record never commanded below "
                              f"{umin:+.1f} µs, so the thruster never left the dead-zone in reverse")
    ur_range, ul_range = (0.5, ur_hi), (ul_lo, -0.5)
    u_l = min(max(prior[0], ul_lo), -0.5)
    u_r = max(min(prior[1], ur_hi), 0.5)
    tau = min(TAU_GRID, key=lambda x: abs(x - tau_prior))
    period = _period_search(P, u_l, u_r, tau) if PERIODIC else None
    # a first fit without the slopes' variation prior sets its scale, then the fit proper
    ridge_on = SLOPE_PRIOR > 0 and P.ng > 0
    if ridge_on:
        P.ridge = np.zeros(P.n_par)
        o = 7 + P.nd
        P.ridge[o:] = 1e12            # the first pass: constant slopes
    u_l, u_r, tau, period = _descend(P, (u_l, u_r, tau, period), ul_range, ur_range)
    if ridge_on:
        _, th = P.solve(u_l, u_r, tau)
        P.set_ridge(th[0], th[1], P.residual(u_l, u_r, tau, th))
        u_l, u_r, tau, period = _descend(P, (u_l, u_r, tau, period), ul_range, ur_range, local=True)
    rss, theta = P.solve(u_l, u_r, tau)
    r = P.residual(u_l, u_r, tau, theta)
    g_r, g_l, d_l, d_q, B = (float(x) for x in theta[:5])
    v = P.v(tau)
    _check_support(v, u_l, u_r, P, umin, umax, ul_lo, ur_hi)
    full = {"g_r": g_r, "g_l": g_l, "d_l": d_l, "d_q": d_q, "B": B, "u_r": u_r, "u_l": u_l, "tau": tau}
    jack = []
    if intervals:
        for b in range(len(P.blocks)):
            ul_b, ur_b, tau_b, per_b = _descend(P, (u_l, u_r, tau, period), ul_range, ur_range, drop=b, local=True)
            _, th_b = P.solve(ul_b, ur_b, tau_b, drop=b)
            jack.append({"g_r": th_b[0], "g_l": th_b[1], "d_l": th_b[2], "d_q": th_b[3], "B": th_b[4], "u_r": ur_b,
                         "u_l": ul_b, "tau": tau_b})
        if period is not None:
            P.set_period(period)
    drift = {}
    if P.ng:                      # the slopes' variation seen in the run: its RMS, relative
        o = 7 + P.nd
        for n, j, cols in (("g_r", 0, slice(o, o + P.ng)), ("g_l", 1, slice(o + P.ng, o + 2 * P.ng))):
            e = P.phi_g @ (theta[cols] / theta[j])
            drift[n] = DRIFT_KAPPA * float(np.sqrt(np.mean(e * e))) * abs(float(theta[j]))
    std, ci = _intervals(full, jack, drift)
    for n in ("u_l", "u_r", "g_l", "g_r"):
        lo, hi = ci[n]
        if jack and hi - lo > abs(full[n]):
            unit = "µs" if n.startswith("u") else "N/µs"
            raise NotIdentifiable(f"{FIELDS[n]}: fitted {full[n]:.4g} {unit}, but its 95 % interval [{lo:.4g}, {hi:.4g}] is "
                                  "wider than the value itself: the record does not pin it down; calibrate again in "
                                  "calmer water, with a quieter depth reading, or with the vehicle trimmed nearer "
                                  "neutral buoyancy (fewer recoveries)")
    # tau: an interval wider than the value, or the search's limits: not identified (the plant file's value kept)
    tau_ok = TAU_GRID[0] * 1.05 < tau < TAU_GRID[-1] / 1.05 and (not jack or ci["tau"][1] - ci["tau"][0] <= tau)
    X, y = P.columns(u_l, u_r, tau)
    d_hat = X[:, 5:7 + P.nd] @ theta[5:7 + P.nd]
    bias = X[:, 7:7 + P.nd] @ theta[7:7 + P.nd]
    dist = {"period_s": period, "amplitude_n": float(np.hypot(theta[5], theta[6])) if period else 0.0,
            "bias_peak_n": float(np.max(np.abs(bias))) if len(bias) else 0.0}
    series = {"t": P.t[P.keep], "force_n": y, "model_n": X @ theta, "residual_n": r, "w_f": P.wf[P.keep],
              "disturbance_n": d_hat, "dist_peak_n": float(np.max(np.abs(d_hat))) if len(d_hat) else 0.0,
              "jackknife": jack}
    return Fit(u_l, u_r, g_l, g_r, B, d_l, d_q, tau if tau_ok else tau_prior, tau_ok, mass_total, std,
               float(np.sqrt(float(r @ r) / len(r))), len(r), float(t[-1] - t[0]), series, ci, dist)


def _intervals(full: dict, jack: list[dict], drift: dict | None = None) -> tuple[dict, dict]:
    """Standard deviations and 95 % intervals: the jackknife's (Student's t, K - 1 degrees of freedom),
    and for a slope, in quadrature, the part of its slow variation a run cannot see (`drift`, normal)."""
    K = len(jack)
    drift = drift or {}
    if K < 2:
        return ({n: math.nan for n in NAMES}, {n: (math.nan, math.nan) for n in NAMES})
    tq = JACK_T95.get(K, 1.96)
    std, ci = {}, {}
    for n in NAMES:
        x = np.array([j[n] for j in jack], dtype=float)
        s = float(math.sqrt((K - 1) / K * np.sum((x - x.mean()) ** 2)))
        dr = drift.get(n, 0.0)
        std[n] = math.hypot(s, dr)
        half = math.hypot(tq * s, 1.96 * dr)
        ci[n] = (full[n] - half, full[n] + half)
    return std, ci


def _check_support(v, u_l, u_r, P, umin, umax, ul_lo, ur_hi):
    dt = P.dt
    if np.sum(v > u_r + 1.0) * dt < MIN_SIDE_S or u_r >= ur_hi - 0.1:
        raise NotIdentifiable(f"deadzone_us[1] and gain_n_per_us[1] (forward): the thruster spent "
                              f"{np.sum(v > u_r + 1.0) * dt:.1f} s beyond the forward edge (fitted {u_r:.1f} µs, largest "
                              f"command {umax:+.1f} µs); the fit needs {MIN_SIDE_S:g} s: record a run whose stairs go "
                              "further forward")
    if np.sum(v < u_l - 1.0) * dt < MIN_SIDE_S or u_l <= ul_lo + 0.1:
        raise NotIdentifiable(f"deadzone_us[0] and gain_n_per_us[0] (reverse): the thruster spent "
                              f"{np.sum(v < u_l - 1.0) * dt:.1f} s beyond the reverse edge (fitted {u_l:.1f} µs, lowest "
                              f"command {umin:+.1f} µs); the fit needs {MIN_SIDE_S:g} s: record a run whose stairs go "
                              "further in reverse")
    inside = np.sum((v > u_l + 1.0) & (v < u_r - 1.0)) * dt
    if inside < MIN_SIDE_S:
        raise NotIdentifiable(f"net_buoyancy_n: the thruster spent only {inside:.1f} s inside the dead-zone, where "
                              f"the buoyancy acts alone; the fit needs {MIN_SIDE_S:g} s")
    wmax = float(np.max(np.abs(P.wf[P.keep])))
    if wmax < 0.03:
        raise NotIdentifiable(f"linear_damping_n_s_per_m and quadratic_damping_n_s2_per_m2: the vehicle never moved "
                              f"faster than {wmax:.3f} m/s; the damping needs speeds of at least 0.03 m/s")
