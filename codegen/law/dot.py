"""Sums of products in the fixed-point lowering (codegen/law/fixed.py): a sum of two or more products
of two signals (a dot product such as Theta-hat^T Xi, a squared norm) is one int64 accumulation of the
exact products, aligned to the finest of their formats, with one rounding: fewer instructions on the
Cortex-M4 (multiply-accumulate) and a tighter round-off than a rounding per product."""
from __future__ import annotations


def dot_chains(g, mono: dict) -> tuple[dict, set]:
    """Sums of two or more products of two signals (a dot product: Theta-hat^T Xi, a squared norm),
    each product and partial sum used only by the next sum and not a named signal: {top sum id:
    ([(a, b), ...], the ids of the products and partial sums it replaces)}, and all those ids."""
    named = {d.node.id for d in g.law.decls.values()}

    def plain_mul(x) -> bool:
        return (x.op == "mul" and x.id not in g.const and x.id not in named and g.uses.get(x.id, 0) == 1
                and not mono.get(x.id) and all(a.id not in g.const and not mono.get(a.id) for a in x.args))

    fused, inner = {}, set()
    users = {}
    for n in g.nodes:
        for a in n.args:
            users.setdefault(a.id, []).append(n)
    for n in g.nodes:
        if n.op != "add" or n.id in g.const:
            continue
        up = users.get(n.id, [])
        if len(up) == 1 and up[0].op == "add" and n.id not in named and g.uses.get(n.id, 0) == 1 \
                and plain_mul(up[0].args[1]) and up[0].args[0] is n:
            continue            # a partial sum: the chain's top is further up
        terms, parts, x = [], [], n
        while x.op == "add" and plain_mul(x.args[1]):
            terms.append(x.args[1])
            if x is not n:
                parts.append(x)
            a = x.args[0]
            if plain_mul(a):
                terms.append(a)
                break
            if not (a.op == "add" and a.id not in named and g.uses.get(a.id, 0) == 1):
                terms = []
                break
            x = a
        else:
            terms = []
        if len(terms) >= 2:
            ids = {t.id for t in terms} | {p.id for p in parts}
            fused[n.id] = ([tuple(t.args) for t in reversed(terms)], ids)
            inner |= ids
    return fused, inner


def dot_fits(F, pairs: list, mag) -> bool:
    """The exact products, aligned to the finest of their formats, sum inside 62 bits."""
    fs = [F.frac[a.id] + F.frac[b.id] for a, b in pairs]
    top = sum((mag(a) + F.err[a.id]) * (mag(b) + F.err[b.id]) for a, b in pairs) * 2.0**max(fs)
    return top < 2.0**62


def lower_dot(F, n, pairs: list, fr: int, emit, mag) -> None:
    """sum a_i b_i in one int64 accumulation (each product exact, aligned to the finest format), one
    rounding to the result's format."""
    E, V = F.err, F.var
    F.dots[n.id] = pairs
    fs = [F.frac[a.id] + F.frac[b.id] for a, b in pairs]
    w = max(fs)
    fr = min(fr, w)
    py, c = [], []
    for (a, b), f in zip(pairs, fs):
        (pa, ca), (pb, cb) = V[a.id], V[b.id]
        k = w - f
        py.append(f"({pa} * {pb} << {k})" if k else f"{pa} * {pb}")
        c.append(f"((int64_t){ca} * {cb}) * {1 << k}" if k else f"(int64_t){ca} * {cb}")
    sh = w - fr
    pys, cs = " + ".join(py), " + ".join(c)
    emit(n, f"_r({pys}, {sh})" if sh else pys, f"(int32_t)abcq_shr_round62({cs}, {sh})" if sh else f"(int32_t)({cs})",
         fr)
    E[n.id] = sum(mag(a) * E[b.id] + mag(b) * E[a.id] + E[a.id] * E[b.id] for a, b in pairs) + (
        2.0**-(fr + 1) if sh else 0.0)
