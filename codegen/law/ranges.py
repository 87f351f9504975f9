"""Range analysis of a traced law: a sound interval for every node over every step the law can take.

- Inputs: their declared ranges.  Tunables: their [tunable] boxes.  Conditions: {0, 1}, decided
  where the operands' intervals allow.
- Linear filter blocks (`L.filter`): the block's states and every node computed from them and the
  block's input alone are linear in (state, input); the step is evaluated on unit vectors to read
  off the recurrence x' = A x + B u and each node's row (C, D), and each node's bound is
  dc * mid(u) +- l1 * half(u), from the DC gain and the l1 norm of its impulse response: a bound for
  any input sequence inside the input's range (docs/laws.md).  The block's start values must be a
  state that such a sequence reaches (checked numerically), so the bound holds from the first step.
- Other states: the declared bound, checked (the next value must stay inside it); or, without one,
  a post-fixed point of the interval iteration R = R u next(R).  A state that neither gives is
  refused: one line naming the state, its file:line and the fix.
Everything else is interval arithmetic, which is sound for every op of the language.
"""
from __future__ import annotations

import math

import numpy as np

from .graph import LawError
from .trace import Graph

INF = math.inf
MAX_ITER = 4000


def _iv_mul(a, b):
    ps = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
    ps = [0.0 if math.isnan(x) else x for x in ps]
    return min(ps), max(ps)


def interval_pass(g: Graph, env: dict, fixed: dict) -> dict:
    """One forward pass over the graph: node id -> (lo, hi).  `env` holds the leaves' intervals
    (states, tunables), `fixed` the intervals known better (filter blocks), intersected in."""
    out = {}
    for n in g.nodes:
        if n.id in g.const:
            c = g.const[n.id]
            out[n.id] = (c, c)
            continue
        a = [out[x.id] for x in n.args]
        op = n.op
        if op == "input":
            d = g.law.decls[n.name]
            r = (float(d.lo), float(d.hi))
        elif op in ("state", "tun"):
            r = env[n.id]
        elif op == "started":
            r = (0.0, 1.0)
        elif op == "copy":
            r = a[0]
        elif op == "add":
            r = (a[0][0] + a[1][0], a[0][1] + a[1][1])
        elif op == "sub":
            r = (a[0][0] - a[1][1], a[0][1] - a[1][0])
        elif op == "neg":
            r = (-a[0][1], -a[0][0])
        elif op == "mul":
            if n.args[0] is n.args[1]:     # x * x: a square, >= 0 (intervals alone would lose that)
                lo, hi = a[0]
                m = max(lo * lo, hi * hi)
                r = (0.0 if lo <= 0.0 <= hi else min(lo * lo, hi * hi), m)
            else:
                r = _iv_mul(a[0], a[1])
        elif op == "div":
            lo, hi = a[1]
            if lo <= 0.0 <= hi:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] divisor range [{lo:.6g}, {hi:.6g}] contains 0; "
                               "keep the divisor away from 0 (a clip, or a parameter bound)")
            r = _iv_mul(a[0], (1.0 / hi, 1.0 / lo))
        elif op == "abs":
            lo, hi = a[0]
            r = (0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi)), max(abs(lo), abs(hi)))
        elif op in ("min", "max"):
            f = min if op == "min" else max
            r = (f(a[0][0], a[1][0]), f(a[0][1], a[1][1]))
        elif op == "clip":
            lo, hi = a[1][0], a[2][0]
            r = (min(max(a[0][0], lo), hi), max(min(a[0][1], hi), lo))
        elif op == "sqrt":
            if a[0][0] < 0.0:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] sqrt of a range reaching {a[0][0]:.6g} < 0; "
                               "make the argument provably >= 0 (a clip at 0, or a sum of squares)")
            r = (math.sqrt(a[0][0]), math.sqrt(a[0][1]))
        elif op == "expn":
            if a[0][0] < 0.0:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] exp_neg of a range reaching {a[0][0]:.6g} < 0; "
                               "make the argument provably >= 0 (a square, or a clip at 0)")
            r = (math.exp(-a[0][1]), math.exp(-a[0][0]))
        elif op == "round":
            r = (math.floor(a[0][0] + 0.5), math.floor(a[0][1] + 0.5))
        elif op == "ball":                 # a component of a projection onto the ball of radius R
            R_ = abs(a[1][0])
            r = (max(a[0][0], -R_), min(a[0][1], R_))
        elif op == "share":                # w_l / max(sum w, floor) of normalise(): in [0, 1] for weights >= 0
            neg = [x for x, ax in zip(n.args[1:], a[1:]) if ax[0] < 0.0]
            if neg:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] normalise: a weight's range reaches "
                               f"{a[1 + n.args[1:].index(neg[0])][0]:.6g} < 0; the weights must be >= 0 "
                               "(memberships, or their products)")
            r = (max(a[0][0], 0.0), min(a[0][1], 1.0))
        elif op in ("lt", "le", "gt", "ge"):
            (al, ah), (bl, bh) = a
            if op in ("gt", "ge"):
                (al, ah), (bl, bh) = (bl, bh), (al, ah)
            true = ah < bl if op in ("lt", "gt") else ah <= bl
            false = al >= bh if op in ("lt", "gt") else al > bh
            r = (1.0, 1.0) if true else (0.0, 0.0) if false else (0.0, 1.0)
        elif op in ("and", "or"):
            f = min if op == "and" else max
            r = (f(a[0][0], a[1][0]), f(a[0][1], a[1][1]))
        elif op == "not":
            r = (1.0 - a[0][1], 1.0 - a[0][0])
        elif op == "select":
            c = a[0]
            r = a[1] if c[0] == 1.0 else a[2] if c[1] == 0.0 else (min(a[1][0], a[2][0]), max(a[1][1], a[2][1]))
        else:  # pragma: no cover - every op of graph.py is above
            raise LawError(f"{n.where}: op {op} has no range rule")
        if n.id in fixed:
            f = fixed[n.id]
            r = (max(r[0], f[0]), min(r[1], f[1]))
            if r[0] > r[1]:  # pragma: no cover - both are sound, so they meet
                r = f
        if not (math.isfinite(r[0]) and math.isfinite(r[1])):
            raise LawError(f"{n.where}: [eq. {n.label or '-'}] the range of this value is not finite; "
                           "bound its operands (clip a state, or narrow a [tunable] box)")
        out[n.id] = r
    return out


# ---- linear filter blocks -----------------------------------------------------------------------
def _cone(g: Graph, f) -> set:
    """Nodes computed from the block's states, its inputs and constants only (the select on
    `started` included: the block is analysed for started steps)."""
    leaves = {s.id for s in f.states} | {i.id for i in f.inputs}
    cone = set(leaves)
    for n in g.nodes:
        if n.id in cone or n.id in g.const or n.op == "started":
            continue
        if n.op == "select":
            if n.args[0].op == "started" and n.args[1].id in cone:
                cone.add(n.id)   # analysed for started steps: the started branch
            continue
        if n.args and not n.is_bool and all(a.id in cone or a.id in g.const for a in n.args) and _linear_op(g, n):
            cone.add(n.id)
    return cone


def _linear_op(g: Graph, n) -> bool:
    """An op that is linear in its non-constant operands (the cone takes only these: a clip, a product of
    two block values, an exponential, ... are left to interval arithmetic, whatever the numerical
    superposition check would see on small test vectors)."""
    if n.op in ("add", "sub", "neg", "copy"):
        return True
    if n.op == "mul":
        return any(a.id in g.const for a in n.args)
    if n.op == "div":
        return n.args[1].id in g.const
    return False


def _evaluate(g: Graph, f, cols_states, cols_inputs, started: bool) -> dict:
    """Every node's value for columns of block states and block inputs (other states at their initial
    values, other inputs 0; unclamped)."""
    k = cols_states.shape[1]
    S = {"started": np.full(k, started), **{d.name: np.full(k, d.init) for d in g.states}}
    ins = {d.name: np.zeros(k) for d in g.inputs}
    for i, s in enumerate(f.states):
        S[s.name] = cols_states[i].copy()
    for j, u in enumerate(f.inputs):
        (ins if u.op == "input" else S)[u.name] = cols_inputs[j].copy()
    return _all_values(g, S, ins, unclamped=True)


def _input_range(g: Graph, u) -> tuple:
    d = g.law.decls[u.name]
    if d.lo is None:   # a state outside the block: only one with a declared bound (an input always has one)
        raise LawError(f"{d.where}: state {d.name} drives a filter block, so it needs a declared bound=(lo, hi)")
    return float(d.lo), float(d.hi)


def linear_bounds(g: Graph, f) -> tuple[dict, dict]:
    """(node id -> (lo, hi)) for the block's cone, and the block's accumulated-error gains
    (node id -> (sum over states of the l1 norm of the node's response to that state, the block's
    state ids))."""
    names = [s.name for s in f.states]
    n, m = len(names), len(f.inputs)
    cone = _cone(g, f)
    for nid in cone:
        node = next(x for x in g.nodes if x.id == nid)
        if node.op == "tun" or any(a.op == "tun" for a in node.args):
            raise LawError(f"{node.where}: [eq. {node.label or '-'}] filter {f.name}: a tunable in a filter block; "
                           "its coefficients must be parameters (the l1 bound is for fixed coefficients)")
    # columns: 0 = zero, 1..n = unit states, n+1..n+m = unit inputs
    X = np.zeros((n, 1 + n + m))
    U = np.zeros((m, 1 + n + m))
    for i in range(n):
        X[i, 1 + i] = 1.0
    for j in range(m):
        U[j, 1 + n + j] = 1.0
    values = _evaluate(g, f, X, U, True)
    nxt = {d.name: values[d.next.id] for d in g.states}
    A = np.array([[nxt[r][1 + c] - nxt[r][0] for c in range(n)] for r in names]).reshape(n, n)
    B = np.array([[nxt[r][1 + n + j] - nxt[r][0] for j in range(m)] for r in names]).reshape(n, m)
    off = np.array([nxt[r][0] for r in names])
    if np.max(np.abs(off)) > 0.0:
        raise LawError(f"{f.where}: filter {f.name}: the recurrence has a constant term; a filter block is linear")
    rng = np.random.default_rng(0)
    X2, U2 = rng.normal(size=(n, 4)), rng.normal(size=(m, 4))
    v2 = _evaluate(g, f, X2, U2, True)
    rows = {}
    for nid in cone:
        col = values[nid]
        C = np.array([col[1 + c] - col[0] for c in range(n)])
        D = np.array([col[1 + n + j] - col[0] for j in range(m)])
        pred = C @ X2 + D @ U2 + col[0]
        if np.max(np.abs(pred - v2[nid])) > 1e-9 * (1.0 + np.max(np.abs(v2[nid]))):
            node = next(x for x in g.nodes if x.id == nid)
            raise LawError(f"{node.where}: [eq. {node.label or '-'}] filter {f.name}: this value is not linear in "
                           f"the block's states and inputs; take it out of the block or declare a bounded state")
        rows[nid] = (C, D)
    rho = max(abs(np.linalg.eigvals(A))) if n else 0.0
    if rho >= 1.0 - 1e-12:
        raise LawError(f"{f.where}: filter {f.name} is not stable (spectral radius {rho:.6g} >= 1); its states "
                       "are unbounded: change the filter's parameters")
    ranges = [_input_range(g, u) for u in f.inputs]
    _check_start(g, f, A, B, ranges)
    mid = np.array([0.5 * (lo + hi) for lo, hi in ranges])
    half = np.array([0.5 * (hi - lo) for lo, hi in ranges])
    ids = list(rows)
    Cm = np.array([rows[i][0] for i in ids]).reshape(len(ids), n)
    Dm = np.array([rows[i][1] for i in ids]).reshape(len(ids), m)
    dc, l1 = Dm.copy(), np.abs(Dm)
    err_l1 = np.zeros(len(ids))
    Ak_B, Ak = B.copy(), np.eye(n)   # A^(k-1) B; A^(k-1): the response to a state perturbation
    for _ in range(MAX_ITER):
        h = Cm @ Ak_B
        dc += h
        l1 += np.abs(h)
        err_l1 += np.abs(Cm @ Ak).sum(axis=1)
        Ak_B, Ak = A @ Ak_B, A @ Ak
        if np.max(np.abs(Ak)) < 1e-13:
            break
    out, acc = {}, {}
    for k, nid in enumerate(ids):
        c = float(dc[k] @ mid)
        w = float(l1[k] @ half)
        out[nid] = (c - w - 1e-9 * abs(c), c + w + 1e-9 * abs(c))
        acc[nid] = (float(err_l1[k]), tuple(s.id for s in f.states))
    return out, acc


def _check_start(g, f, A, B, ranges) -> None:
    """The block's values at init and after its first (not started) step must be states that constant
    inputs inside their ranges hold (a steady state), or one step from one."""
    names = [s.name for s in f.states]
    n = len(names)
    dec = {d.name: d for d in g.states}
    Xs = np.linalg.solve(np.eye(n) - A, B)    # the steady state for each unit input (n x m)
    init = np.array([dec[nm].init for nm in names])
    if not _reachable(init, Xs, A, B, ranges):
        raise LawError(f"{dec[names[0]].where}: filter {f.name}: initial values {tuple(init)} are not a steady "
                       "state of the filter for inputs in their ranges; start it at one")
    rng = np.random.default_rng(1)
    k = 8
    S = {"started": np.zeros(k, dtype=bool), **{d.name: np.full(k, d.init) for d in g.states}}
    ins = {d.name: rng.uniform(float(d.lo), float(d.hi), k) for d in g.inputs}
    values = _all_values(g, S, ins, unclamped=False)
    for j in range(k):
        x0 = np.array([values[dec[nm].next.id][j] for nm in names])
        if not _reachable(x0, Xs, A, B, ranges):
            raise LawError(f"{dec[names[0]].where}: filter {f.name}: the values after the first step {tuple(x0)} are "
                           "not a state the filter reaches from a steady state; start it at a steady state")


def _reachable(x, Xs, A, B, ranges) -> bool:
    """x = Xs w (steady for inputs w), or A Xs w + B u, with w, u inside the inputs' ranges."""
    tol = 1e-7 * (1.0 + np.max(np.abs(x)))
    lo = np.array([r[0] for r in ranges])
    hi = np.array([r[1] for r in ranges])
    slack = 1e-6 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    for M, parts in ((Xs, 1), (np.column_stack([A @ Xs, B]), 2)):
        sol, *_ = np.linalg.lstsq(M, x, rcond=None)
        if np.max(np.abs(M @ sol - x)) <= tol:
            lo2, hi2, sl = np.tile(lo, parts), np.tile(hi, parts), np.tile(slack, parts)
            if np.all(sol >= lo2 - sl) and np.all(sol <= hi2 + sl):
                return True
    return False


def _all_values(g: Graph, S: dict, ins: dict, unclamped: bool) -> dict:
    """Every node's value (batched numpy), for the linear analysis."""
    from .floatgen import node_values

    k = len(next(iter(S.values())))
    return node_values(g, S, ins, {d.name: np.full(k, d.value) for d in g.tunables}, clamp=not unclamped)


# ---- the whole analysis -------------------------------------------------------------------------
def analyse(g: Graph) -> tuple[dict, dict]:
    """(node id -> (lo, hi)) for every node, and the filter nodes' accumulated-error gains (node id ->
    (gain, the ids of the block's states): a per-step error e of the block's states adds at most
    gain e to the node, over any number of steps)."""
    fixed, acc = {}, {}
    in_filter = {}
    for f in g.law.filters:
        b, a = linear_bounds(g, f)
        fixed.update(b)
        acc.update(a)
        for st in f.states:
            in_filter[st.id] = f
    env = {}
    for d in g.tunables:
        env[d.node.id] = tuple(d.box)
    free = []
    for d in g.states:
        if d.node.id in in_filter:
            env[d.node.id] = fixed[d.node.id]
        elif d.lo is not None:
            env[d.node.id] = (d.lo, d.hi)
        else:
            env[d.node.id] = (d.init, d.init)
            free.append(d)
    r = interval_pass(g, env, fixed)
    for it in range(MAX_ITER):
        grew = False
        for d in free:
            lo, hi = env[d.node.id]
            nlo, nhi = r[d.next.id]
            if nlo < lo or nhi > hi:
                w = 1e-9 * (1.0 + abs(lo) + abs(hi))
                env[d.node.id] = (min(lo, nlo) - w, max(hi, nhi) + w)
                grew = True
        if not grew:
            break
        r = interval_pass(g, env, fixed)
    else:
        d = next(d for d in free if not (r[d.next.id][0] >= env[d.node.id][0] and r[d.next.id][1] <= env[d.node.id][1]))
        raise LawError(f"{d.where}: state {d.name} is unbounded: its range grows without limit "
                       f"(reached [{env[d.node.id][0]:.6g}, {env[d.node.id][1]:.6g}] {d.unit}); clip its next value, "
                       "declare bound=(lo, hi) with a clip that keeps it, or make it a filter block")
    for d in g.states:
        if d.lo is not None and d.node.id not in in_filter:
            lo, hi = r[d.next.id]
            if lo < d.lo - 1e-12 * (1 + abs(d.lo)) or hi > d.hi + 1e-12 * (1 + abs(d.hi)):
                raise LawError(f"{d.where}: state {d.name}: its next value reaches [{lo:.6g}, {hi:.6g}] {d.unit}, "
                               f"outside its declared bound [{d.lo:g}, {d.hi:g}]; clip the next value to the bound")
    return r, acc
