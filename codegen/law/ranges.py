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
        elif op == "round":
            r = (math.floor(a[0][0] + 0.5), math.floor(a[0][1] + 0.5))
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
    """Nodes computed from the block's states, its input and constants only (the select on
    `started` included: the block is analysed for started steps)."""
    leaves = {s.id for s in f.states} | {f.input.id}
    cone = set(leaves)
    for n in g.nodes:
        if n.id in cone or n.id in g.const:
            continue
        if n.op == "started":
            continue
        if n.op == "select":
            if n.args[0].op == "started" and n.args[1].id in cone:
                cone.add(n.id)   # analysed for started steps: the started branch
            continue
        if n.args and not n.is_bool and all(a.id in cone or a.id in g.const for a in n.args):
            cone.add(n.id)
    return cone


def linear_bounds(g: Graph, f) -> tuple[dict, dict]:
    """(node id -> (lo, hi)) for the block's cone, and the block's accumulated-error gains
    (node id -> sum over states of the l1 norm of the node's response to that state)."""
    names = [s.name for s in f.states]
    n = len(names)
    cone = _cone(g, f)
    ins = {d.name: np.zeros(n + 2) for d in g.inputs}
    # columns: 0 = zero, 1..n = unit state, n+1 = unit input
    S = {"started": np.ones(n + 2, dtype=bool), **{d.name: np.zeros(n + 2) for d in g.states}}
    for i, nm in enumerate(names):
        S[nm][1 + i] = 1.0
    inp = f.input
    if inp.op != "input":
        raise LawError(f"{f.where}: filter {f.name}: its input must be an input of the law (L.input)")
    ins[inp.name] = np.zeros(n + 2)
    ins[inp.name][n + 1] = 1.0
    values = _all_values(g, S, ins, unclamped=True)
    nxt = {d.name: values[d.next.id] for d in g.states}
    A = np.array([[nxt[r][1 + c] - nxt[r][0] for c in range(n)] for r in names])
    B = np.array([nxt[r][n + 1] - nxt[r][0] for r in names])
    off = np.array([nxt[r][0] for r in names])
    if np.max(np.abs(off)) > 0.0:
        raise LawError(f"{f.where}: filter {f.name}: the recurrence has a constant term; a filter block is linear")
    # superposition check on random points: the cone must be linear
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 4))
    U = rng.normal(size=4)
    S2 = {"started": np.ones(4, dtype=bool), **{d.name: np.zeros(4) for d in g.states}}
    for i, nm in enumerate(names):
        S2[nm] = X[i].copy()
    ins2 = {d.name: np.zeros(4) for d in g.inputs}
    ins2[inp.name] = U.copy()
    v2 = _all_values(g, S2, ins2, unclamped=True)
    rows = {}
    for nid in cone:
        col = values[nid]
        C = np.array([col[1 + c] - col[0] for c in range(n)])
        D = col[n + 1] - col[0]
        pred = C @ X + D * U + col[0]
        scale = 1.0 + np.max(np.abs(v2[nid]))
        if np.max(np.abs(pred - v2[nid])) > 1e-9 * scale:
            node = next(x for x in g.nodes if x.id == nid)
            raise LawError(f"{node.where}: [eq. {node.label or '-'}] filter {f.name}: this value is not linear in "
                           f"the block's states and input; take it out of the block or declare a bounded state")
        rows[nid] = (C, D, col[0])
    rho = max(abs(np.linalg.eigvals(A))) if n else 0.0
    if rho >= 1.0 - 1e-12:
        raise LawError(f"{f.where}: filter {f.name} is not stable (spectral radius {rho:.6g} >= 1); its states "
                       "are unbounded: change the filter's parameters")
    dec = {d.name: d for d in g.states}
    lo_u, hi_u = (float(g.law.decls[inp.name].lo), float(g.law.decls[inp.name].hi))
    _check_start(g, f, A, B, lo_u, hi_u, dec)
    mid, half = 0.5 * (lo_u + hi_u), 0.5 * (hi_u - lo_u)
    out, acc = {}, {}
    ids = list(rows)
    Cm = np.array([rows[i][0] for i in ids]) if ids else np.zeros((0, n))
    Dm = np.array([rows[i][1] for i in ids])
    dc = Dm.copy()
    l1 = np.abs(Dm)
    err_l1 = np.zeros(len(ids))
    Ak_B = B.copy()            # A^(k-1) B
    Ak = np.eye(n)             # A^(k-1): the response to a state perturbation
    for _ in range(MAX_ITER):
        h = Cm @ Ak_B
        dc += h
        l1 += np.abs(h)
        err_l1 += np.abs(Cm @ Ak).sum(axis=1)
        Ak_B = A @ Ak_B
        Ak = A @ Ak
        if np.max(np.abs(Ak)) < 1e-13:
            break
    for k, nid in enumerate(ids):
        c = dc[k] * mid
        out[nid] = (c - l1[k] * half - 1e-9 * abs(c), c + l1[k] * half + 1e-9 * abs(c))
        acc[nid] = float(err_l1[k])
    return out, acc


def _check_start(g, f, A, B, lo_u, hi_u, dec) -> None:
    """The block's values at init and after its first (not started) step must be states that a
    constant input inside the range holds (a steady state), or one step from one."""
    names = [s.name for s in f.states]
    n = len(names)
    xs = np.linalg.solve(np.eye(n) - A, B) if n else np.zeros(0)   # the steady state for input 1
    init = np.array([dec[nm].init for nm in names])
    if not _reachable(init, xs, A, B, lo_u, hi_u):
        raise LawError(f"{dec[names[0]].where}: filter {f.name}: initial values {tuple(init)} are not a steady "
                       f"state of the filter for an input in [{lo_u:g}, {hi_u:g}]; start it at one")
    rng = np.random.default_rng(1)
    k = 8
    S = {"started": np.zeros(k, dtype=bool), **{d.name: np.full(k, d.init) for d in g.states}}
    ins = {d.name: rng.uniform(float(d.lo), float(d.hi), k) for d in g.inputs}
    values = _all_values(g, S, ins, unclamped=False)
    for j in range(k):
        x0 = np.array([values[dec[nm].next.id][j] for nm in names])
        if not _reachable(x0, xs, A, B, lo_u, hi_u):
            raise LawError(f"{dec[names[0]].where}: filter {f.name}: the values after the first step {tuple(x0)} are "
                           "not a state the filter reaches from a steady state; start it at a steady state")


def _reachable(x, xs, A, B, lo, hi) -> bool:
    """x = xs w (steady for input w), or A xs w + B u, with w, u in [lo, hi]."""
    tol = 1e-7 * (1.0 + np.max(np.abs(x)))
    M = np.column_stack([A @ xs, B])
    sol, *_ = np.linalg.lstsq(M, x, rcond=None)
    ok = np.max(np.abs(M @ sol - x)) <= tol and all(lo - 1e-6 * (1 + abs(lo)) <= s <= hi + 1e-6 * (1 + abs(hi))
                                                     for s in sol)
    if ok:
        return True
    w = float(np.dot(xs, x) / max(np.dot(xs, xs), 1e-300))
    return bool(np.max(np.abs(xs * w - x)) <= tol and lo - 1e-9 <= w <= hi + 1e-9)


def _all_values(g: Graph, S: dict, ins: dict, unclamped: bool) -> dict:
    """Every node's value (batched numpy), for the linear analysis."""
    from .floatgen import node_values

    return node_values(g, S, ins, {d.name: np.full(len(next(iter(ins.values()))), d.value) for d in g.tunables},
                       clamp=not unclamped)


# ---- the whole analysis -------------------------------------------------------------------------
def analyse(g: Graph) -> tuple[dict, dict]:
    """(node id -> (lo, hi)) for every node, and the filter nodes' accumulated-error gains."""
    fixed, acc = {}, {}
    in_filter = {}
    for f in g.law.filters:
        b, a = linear_bounds(g, f)
        fixed.update(b)
        acc.update(a)
        for s in f.states:
            in_filter[s.id] = f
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
