"""The overflow proof of the fixed-point lowering (codegen/law/fixed.py): every node's integer inside int32
at its format, from the exact range and the round-off bound, or from the integer computation itself where
that is tighter (interval analysis of the integers: a clamp's limits, sums, products, quotients, roots)."""
from __future__ import annotations

import math

from .graph import LawError
from .mul import I31


class Overflow(LawError):
    """A node whose integer the proof cannot keep inside int32 at its format (design retries coarser)."""

    def __init__(self, msg: str, nid: int):
        super().__init__(msg)
        self.nid = nid


def prove(F, g, acc: dict) -> None:
    """Every node's integer fits int32: (|range| + accumulated filter error + round-off) 2^f < 2^31."""
    nxt = {d.node.id: d.next.id for d in g.states}

    def dev_of(nid: int) -> float:
        """The accumulated deviation of a filter block's node: its gain times the block's per-step error."""
        if nid not in acc:
            return 0.0
        gain, block = acc[nid]
        return gain * max((F.err.get(nxt[s], 0.0) for s in block), default=0.0)

    # fb: a bound of |the integer's value| (real units), from the exact range and the round-off, or from
    # the integer computation itself where that is tighter (a clamp; a product of two bounded
    # integers; a quotient by an integer divisor bounded away from 0)
    fb: dict = {}
    for n in g.nodes:
        f = F.frac.get(n.id)
        if n.id in g.const:
            fb[n.id] = abs(g.const[n.id])
        if f is None or n.id not in F.ranges or n.id in g.const:
            continue
        lo, hi = F.ranges[n.id]
        err = F.err.get(n.id, 0.0)
        if n.op == "state":          # last step's next value: its round-off is this value's
            d = g.law.decls[n.name]
            err = F.err.get(d.next.id, 0.0)
            if d.next.id in F.bound:
                fb[n.id] = max(abs(x) for x in F.bound[d.next.id]) * 2.0**-F.frac[d.next.id]
        m_real = max(abs(lo), abs(hi)) + dev_of(n.id) + err
        if n.id in F.bound:          # clamped: the integer's bound is the clamp's
            m_real = max(abs(x) for x in F.bound[n.id]) * 2.0**-f
        elif n.op == "mul" and all(a.id in fb for a in n.args) and n.args[0].id not in g.const \
                and n.args[1].id not in g.const:
            m_real = min(m_real, fb[n.args[0].id] * fb[n.args[1].id] + 2.0**-(f + 1))
        elif n.op in ("add", "sub") and n.id not in F.dots and all(a.id in fb for a in n.args):
            m_real = min(m_real, fb[n.args[0].id] + fb[n.args[1].id] + 2.0**-f)
        elif n.op in ("neg", "abs") and n.args[0].id in fb:
            m_real = min(m_real, fb[n.args[0].id])
        elif n.op in ("select", "min", "max") and all(a.id in fb for a in n.args[-2:]):
            m_real = min(m_real, max(fb[a.id] for a in n.args[-2:]) + 2.0**-f)
        elif n.id in F.scaled and F.scaled[n.id][0] in fb:
            m_real = min(m_real, fb[F.scaled[n.id][0]] * F.scaled[n.id][1] + 2.0**-f)
        elif n.id in F.dots and all(a.id in fb and b.id in fb for a, b in F.dots[n.id]):
            m_real = min(m_real, sum(fb[a.id] * fb[b.id] for a, b in F.dots[n.id]) + 2.0**-f)
        elif n.op == "sqrt" and n.id in F.dots and all(a.id in fb for a, _ in F.dots[n.id]):
            m_real = min(m_real, math.sqrt(sum(fb[a.id] ** 2 for a, _ in F.dots[n.id]) + 1.0) + 2.0**-f)
        elif n.op == "sqrt" and n.args[0].id in fb:
            m_real = min(m_real, math.sqrt(fb[n.args[0].id]) + 2.0**-f)
        elif n.op == "div" and n.id in F.divisor_floor and n.args[0].id in fb:
            m_real = min(m_real, fb[n.args[0].id] / F.divisor_floor[n.id] + 2.0**-f)
        fb[n.id] = min(fb.get(n.id, math.inf), m_real)
        m = fb[n.id] * 2.0**f
        if m >= I31 and n.id not in F.bound:     # a clamp's limits are int32 already
            raise Overflow(f"{n.where}: [eq. {n.label or '-'}] value in Q.{f} may reach {m:.4g} >= 2^31 (range "
                           f"[{lo:.6g}, {hi:.6g}] plus round-off {dev_of(n.id) + err:.3g}); narrow the ranges", n.id)
    F.filter_dev = {nid: dev_of(nid) for nid in acc}
