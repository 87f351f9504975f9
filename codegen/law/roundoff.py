"""The per-step round-off bound of a fixed-point law, and its check against exact arithmetic.

`bounds(F)`: for every stored signal and every state's next value, the bound on |fixed - exact|
over one step from the same state and inputs (the state taken as the fixed one's value, exactly),
propagated op by op in codegen/law/fixed.py (each op's rounding, the constants' and the run-time
gains' quantisation, through the operands' ranges).  The bound is for the same branches: where a
condition of a select could go the other way within the round-off (the dead-zone switch at 0), the
exact step is taken on the fixed step's branch, as Daisy and FPTaylor bound straight-line code;
round() (the whole-µs PWM) adds its one possible flip, 1.

`measure(F, n, seed)`: draws n states along random closed-loop-like input sequences (so they lie
inside the analysed ranges), random gains inside their boxes, runs the twin and the float64 step
on the same values, and returns {field: (bound, largest difference seen)}.
"""
from __future__ import annotations

import math

import numpy as np

from .emit import _namespace, twin_source
from .fixed import FixedLaw
from .floatgen import BatchLaw, compile_step


def bounds(F: FixedLaw) -> dict:
    g = F.g
    out = {}
    for d in g.states:
        f_next = F.frac.get(d.next.id)
        f = F.frac[d.node.id]
        extra = 2.0 ** -(f + 1) if f_next is not None and f_next > f else 0.0
        out[d.name] = F.err.get(d.next.id, 0.0) + extra
    for d in g.signals:
        out[d.name] = F.err.get(d.node.id, 0.0)
    return out


def _samples(F: FixedLaw, n: int, rng) -> list:
    """(state dict of reals, inputs, tunables) drawn along random input sequences of the float law."""
    g = F.g
    lanes = max(1, min(500, n // 20))
    steps_between = 7
    law = BatchLaw(g, lanes)
    law.tun = {d.name: rng.uniform(d.box[0], d.box[1], lanes) for d in g.tunables}
    st = law.init()
    ins = {d.name: rng.uniform(d.lo, d.hi, lanes) for d in g.inputs}
    out = []
    k = 0
    first = g.inputs[0]
    follow = np.arange(lanes) % 2 == 0     # half the lanes: the first input follows the others slowly
    while len(out) < n:
        for d in g.inputs:   # piecewise constant with jumps, plus noise: steps and drifts alike
            jump = rng.random(lanes) < 0.02
            ins[d.name] = np.where(jump, rng.uniform(d.lo, d.hi, lanes), ins[d.name])
            ins[d.name] = np.clip(ins[d.name] + rng.normal(0, 1e-4 * (d.hi - d.lo), lanes), d.lo, d.hi)
        if len(g.inputs) > 1:  # as a closed loop does: the measurement approaches the set-point
            tgt = ins[g.inputs[1].name]
            ins[first.name] = np.where(follow, ins[first.name] + 0.05 * (tgt - ins[first.name]), ins[first.name])
        nxt = {d.name: np.rint(np.clip(ins[d.name] + rng.normal(0, 2e-4 * (d.hi - d.lo), lanes), d.lo, d.hi))
               for d in g.inputs}
        if k % steps_between == 0 and k > 0:
            for j in range(lanes):
                out.append(({key: (bool(v[j]) if key == "started" else float(v[j])) for key, v in st.items()},
                            {key: int(v[j]) for key, v in nxt.items()},
                            {key: float(v[j]) for key, v in law.tun.items()}))
        st, _ = law.step(st, nxt)
        k += 1
        if k % 50 == 0:   # fresh gains now and then
            law.tun = {d.name: rng.uniform(d.box[0], d.box[1], lanes) for d in g.tunables}
    return out[:n]


def measure(F: FixedLaw, n: int = 100_000, seed: int = 1) -> dict:
    from .. import fixedpoint as fx
    from .emit import FixedTwin

    g = F.g
    rng = np.random.default_rng(seed)
    ns = _namespace(F)
    exec(compile(twin_source(F, all_values=True), "<twin values>", "exec"), ns)
    tstep = ns["step"]
    selects = {n_.id: n_.args[0].id for n_ in g.nodes if n_.op == "select" and n_.id in F.frac}
    fstep = compile_step(g, forced=selects)
    twin = FixedTwin(F)
    B = bounds(F)
    seen = {k: 0.0 for k in B}
    frac_of = {d.name: F.frac[d.node.id] for d in g.states}
    sig_frac = {name: frac for name, nid, frac, is_int, kind in F.stored if kind == "signal"}
    ins_names = [d.name for d in g.inputs]
    for S, I, T in _samples(F, n, rng):
        Sq = {"started": int(S["started"]), "sat_events": 0, "input_clamps": 0}
        Sr = {"started": S["started"]}
        for d in g.states:
            q = int(round(S[d.name] * 2 ** frac_of[d.name]))
            Sq[d.name] = q
            Sr[d.name] = q * 2.0 ** -frac_of[d.name]
        bits = tuple(fx.f32_bits_of(T[s]) for s in F.slots)
        Treal = {s: fx.f32_value(b) for s, b in zip(F.slots, bits)}
        K = twin._k(twin.gains_vector(bits))
        N, vals = tstep(Sq, *[I[k] for k in ins_names], K)
        forced = {sid: bool(vals[cid]) if cid in vals else bool(Sq["started"]) for sid, cid in selects.items()}
        new, sig = fstep(Sr, {k: float(I[k]) for k in ins_names}, Treal, forced)
        for d in g.states:
            dv = abs(N[d.name] * 2.0 ** -frac_of[d.name] - new[d.name])
            seen[d.name] = max(seen[d.name], dv)
        for name, f in sig_frac.items():
            dv = abs(N[name] * 2.0 ** -f - sig[name])
            seen[name] = max(seen[name], dv)
    return {k: (B[k], seen[k]) for k in B}


def report(F: FixedLaw, n: int = 100_000, seed: int = 1) -> list[dict]:
    rows = []
    for k, (b, s) in measure(F, n, seed).items():
        rows.append(dict(field=k, bound=b, seen=s, holds=s <= b * (1 + 1e-12) + 1e-300,
                         ratio=(b / s) if s > 0 else math.inf))
    return rows
