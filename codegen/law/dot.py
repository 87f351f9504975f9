"""Sums of products in the fixed-point lowering (codegen/law/fixed.py): a sum of two or more products
of two signals (a dot product such as Theta-hat^T Xi, a squared norm) is one int64 accumulation of the
exact products, aligned to the finest of their formats, with one rounding: fewer instructions on the
Cortex-M4 (multiply-accumulate) and a tighter round-off than a rounding per product."""
from __future__ import annotations


def dot_chains(g, mono: dict) -> tuple[dict, set, dict]:
    """Sums of two or more products of two signals (a dot product: Theta-hat^T Xi, a squared norm),
    each product and partial sum used only by the next sum and not a named signal: {top sum id:
    ([(a, b), ...], the ids of the products and partial sums it replaces)}, all those ids, and
    {sqrt node id: top sum id} for a sum of squares whose only use is a square root (a norm: the
    sum is then never rounded to int32, lower_root)."""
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
    roots = {}
    for top, (pairs, ids) in fused.items():      # a sum of squares under a sqrt: its root from the int64 sum
        up = users.get(top, [])
        if len(up) == 1 and up[0].op == "sqrt" and top not in named and all(a is b for a, b in pairs):
            roots[up[0].id] = top
            ids.add(top)
            inner.add(top)
    return fused, inner, roots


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


def lower_root(F, n, top, pairs: list, fr: int, emit, mag) -> None:
    """sqrt(sum x_i^2): the squares summed in int64 at the finest format that holds the sum in 62 bits
    (a square of a finer format rounded down to it, half up), the root by abcq_isqrt64 of the sum shifted
    to twice the result's format: the norm keeps its precision whatever the sum's range."""
    import math

    E, V = F.err, F.var
    fs = [F.frac[a.id] * 2 for a, _ in pairs]
    total = sum((mag(a) + E[a.id]) ** 2 for a, _ in pairs) + 1.0
    w = min(max(fs), int(math.floor(61.0 - math.log2(total))))
    pre = [max(0, (f - w + 1) // 2) for f in fs]                 # each operand's rounding shift
    sq = [2 * (F.frac[a.id] - h) for (a, _), h in zip(pairs, pre)]
    if len(set(sq)) == 1 and sq[0] <= w:
        w = sq[0]                    # all squares in one format: no alignment shift
    py, c, rounded = [], [], 0.0
    for (a, _), f in zip(pairs, fs):
        pa, ca = V[a.id]
        s_ = f - w
        if s_ > 0:              # the operand rounded to a coarser format first (int32), then squared exactly
            h = (s_ + 1) // 2
            rounded += 2.0 * (mag(a) + E[a.id]) * 2.0**-(F.frac[a.id] - h + 1) + 2.0**-(2 * (F.frac[a.id] - h + 1))
            s_ = 2 * (F.frac[a.id] - h) - w
            pa, ca = f"_r({pa}, {h})", f"abcq_shr_round32({ca}, {h})"
        if s_ < 0:
            py.append(f"({pa} * {pa} << {-s_})")
            c.append(f"((int64_t){ca} * {ca}) * {1 << -s_}")
        else:
            py.append(f"{pa} * {pa}")
            c.append(f"(int64_t){ca} * {ca}")
    fr = min(fr, (w + 2) // 2)
    k = 2 * fr - w
    pys, cs = " + ".join(py), " + ".join(c)
    if k >= 0:
        emit(n, f"_isqrt(({pys}) << {k})", f"(int32_t)abcq_isqrt64((uint64_t)({cs}) << {k})", fr)
        e_sum = 0.0
    else:
        emit(n, f"_isqrt(_r({pys}, {-k}))", f"(int32_t)abcq_isqrt64((uint64_t)abcq_shr_round62({cs}, {-k}))", fr)
        e_sum = 2.0**-(2 * fr + 1)
    F.dots[n.id] = pairs
    F.root_pre[n.id] = {a.id: h for (a, _), h in zip(pairs, pre)}
    e_sum += sum(2.0 * mag(a) * E[a.id] + E[a.id] ** 2 for a, _ in pairs) + rounded
    lo = F.ranges[top][0]
    E[n.id] = (e_sum / (2.0 * math.sqrt(lo)) if lo > 0 else math.sqrt(e_sum)) + 2.0**-fr


def ball_bound(F, g, n, mag):
    """A bound of |the integer| of project_ball's component x R / max(m, R) without a clamp, or None
    (then the component is clamped to [-R, R]):
    m is the root of the squares of the same x's (lower_root), so |x| <= m + eta (the root's and the
    operand's roundings), and the quotient is at most (R + its error) / max(m, R) + its rounding."""
    a, r = n.args
    if a.op != "mul" or r.id not in g.const:
        return None
    x, sc = a.args
    if sc.op != "div" or sc.args[0].id not in g.const or sc.args[1].op != "max":
        return None
    m = next((y for y in sc.args[1].args if y.op == "sqrt"), None)
    if m is None or m.id not in F.root_pre or x.id not in F.root_pre[m.id] or x.id not in F.frac:
        return None
    R = abs(g.const[r.id])
    h, fx, fm = F.root_pre[m.id][x.id], F.frac[x.id], F.frac[m.id]
    eta = 2.0 * 2.0**-fm + (2.0**-(fx - h + 1) if h else 0.0)    # the root's floor (and its argument's rounding)
    q = 2.0**-(F.frac[sc.args[1].id] + 1)           # R in the max's format
    num = abs(g.const[sc.args[0].id]) + 2.0**-30    # the numerator's literal (its error, generously)
    rho = 2.0**-(F.frac[sc.id] + 1)
    m_hi = mag(m) + F.err.get(m.id, 0.0)
    # max(m, R) >= max(m, R) - q in the integer: (m + eta) num / (max(m, R) - q) <= num (R + eta) / (R - q)
    return num * (1.0 + (eta + q) / (R - q)) + (m_hi + eta) * rho + 2.0**-(F.frac[a.id] + 1)


def ball_error(F, g, n, mag):
    """A round-off bound of project_ball's component from the projection being 1-Lipschitz in the
    2-norm: |P(x~)_i - P(x)_i| <= ||x~ - x|| <= sqrt(sum E_j^2) over the projected vector, plus the
    local rounding of P(x~) itself (the root, R in the max, the quotient, the product), or None
    where n is not the pattern project_ball traces."""
    import math

    a, r = n.args
    if a.op != "mul" or r.id not in g.const:
        return None
    x, sc = a.args
    if sc.op != "div" or sc.args[0].id not in g.const or sc.args[1].op != "max":
        return None
    m = next((y for y in sc.args[1].args if y.op == "sqrt"), None)
    if m is None or m.id not in F.root_pre or x.id not in F.root_pre[m.id] or m.id not in F.dots:
        return None
    R = abs(g.const[r.id])
    fm = F.frac[m.id]
    pre = F.root_pre[m.id]
    xs = [p for p, _ in F.dots[m.id]]
    moved = math.sqrt(sum(F.err[p.id] ** 2 for p in xs))
    # the root of x~ computed: each operand's pre-rounding (a vector of that 2-norm), the sum's rounding
    # to twice the root's format, the integer root's floor
    pre_r = math.sqrt(sum((2.0**-(F.frac[p.id] - pre[p.id] + 1) if pre[p.id] else 0.0) ** 2 for p in xs))
    e_m = pre_r + math.sqrt(2.0**-(2 * fm + 1)) + 2.0**-fm
    q = 2.0**-(F.frac[sc.args[1].id] + 1)
    e_d = e_m + q
    rho = 2.0**-(F.frac[sc.id] + 1)
    num_err = abs(abs(g.const[sc.args[0].id]) - R) + 2.0**-30
    x_hi = mag(x) + F.err.get(x.id, 0.0)
    # |x_i| |R/d~ - R/d| <= e_d |x_i| / max(m, R) R / (d~ ...) <= e_d (1 + e_d / (R - e_d))
    local = e_d * (1.0 + e_d / (R - e_d)) + x_hi * (rho + num_err / R) + 2.0**-(F.frac[a.id] + 1)
    return moved + local
