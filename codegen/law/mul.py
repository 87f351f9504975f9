"""Products and quotients of the fixed-point lowering (codegen/law/fixed.py): by a signal, by a
constant (its format chosen for the most bits, or for a shift of 32 where that costs at most two
bits: one multiply on the Cortex-M4), and by a tunable's run-time constant c k^p (abcq_gain)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .. import fixedpoint as fx
from .graph import LawError

I31 = 2**31 - 1


def _const_frac(c: float, cap: int = 62) -> int:
    """The most fraction bits (<= cap) with round(|c| 2^f) <= INT32_MAX."""
    a = abs(c)
    if a == 0.0:
        return cap
    f = min(cap, max(0, int(math.floor(math.log2(I31 / a)))))
    while f > 0 and round(a * 2**f) > I31:
        f -= 1
    if round(a * 2**f) > I31:
        raise ValueError(c)
    return f


def _q(c: float, f: int) -> int:
    return int(math.floor(c * 2.0**f + 0.5))


def fx_c_int(v: int) -> str:
    v = int(v)
    if v == -(2**31):
        return "(-2147483647 - 1)"
    return f"({v})" if v < 0 else str(v)


@dataclass
class Gain:
    """A run-time constant derived from a tunable: round(c v^p 2^frac) for its float32 value v."""

    name: str
    source: str
    power: int
    factor: float
    frac: int
    cq: int
    fc: int
    q_default: int
    q_max: int
    doc: str

    @property
    def max_value(self) -> float:
        return self.q_max * 2.0**-self.frac



def lower_mul(F, g, n, op, fr, mono, tun_decl, emit, mag) -> None:
    a, b = n.args
    E, V, R = F.err, F.var, F.ranges
    ma, mb = mono.get(a.id), mono.get(b.id)
    if op == "div":
        if b.id in g.const:
            _mul_const(F, g, n, a, 1.0 / g.const[b.id], fr, emit, mag)
            return
        if mb:
            if ma:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] a ratio of two tunables; a tunable enters as "
                               "c k, c k^2 or c / k times a signal")
            _mul_gain(F, g, n, a, (mb[0], -mb[1], 1.0 / mb[2]), fr, tun_decl, emit, mag)
            return
        lo, hi = R[b.id]
        neg = hi < 0
        if a.id in g.const:            # a constant numerator: an int32 literal with the most bits
            c = g.const[a.id]
            fa = _const_frac(c, 30)
            k = _q(c, fa)
            pa, ca, ea, ma_ = str(k), fx_c_int(k), abs(k * 2.0**-fa - c), abs(c)
        else:
            fa = F.frac[a.id]
            (pa, ca), ea, ma_ = V[a.id], E[a.id], mag(a)
        fb = F.frac[b.id]
        sh = fr - fa + fb
        pre = 0
        if sh < 0:
            pre, sh = -sh, 0
            if ma_ / min(abs(lo), abs(hi)) * 2.0**(fa - fb) >= I31:
                raise LawError(f"{n.where}: [eq. {n.label or '-'}] the quotient does not fit int32 at the numerator's "
                               "format; narrow the numerator's range or raise the divisor's")
        if math.log2(ma_ * 2**fa + 1) + sh > 62:
            raise LawError(f"{n.where}: [eq. {n.label or '-'}] the division needs more than 62 bits; narrow the "
                           "numerator's range or raise the divisor's")
        pb, cb = V[b.id]
        s = "-" if neg else ""
        py = f"_div({s}{pa}, {s}{pb}, {sh})"
        c = f"abcq_div_q({s}(int64_t){ca}, {s}{cb}, {sh}, &sat)"
        if pre:
            fr = fa - fb - pre
            py, c = f"_r({py}, {pre})", f"abcq_shr_round32({c}, {pre})"
        emit(n, py, c, fr + pre if pre else fr)
        if pre:
            F.frac[n.id] = fa - fb - pre
        dmin = min(abs(lo), abs(hi))
        dfix = dmin - E[b.id]          # the integer divisor's distance from 0
        if b.op == "max" and not neg:  # max(x, c), c > 0: the integer divisor is c's integer or more
            cs = [g.const[x.id] for x in b.args if x.id in g.const and g.const[x.id] > 0]
            if cs:
                dfix = max(dfix, min(dmin, max(cs)) - 2.0**-(fb + 1))
        dfix = max(dfix, 1e-300)
        F.divisor_floor[n.id] = dfix
        E[n.id] = ea / dfix + ma_ * E[b.id] / (dmin * dfix) + 2.0**-(F.frac[n.id] + 1) * (2 if pre else 1)
        return
    if a.id in g.const or b.id in g.const:
        x, c = (b, g.const[a.id]) if a.id in g.const else (a, g.const[b.id])
        _mul_const(F, g, n, x, c, fr, emit, mag)
        return
    if ma or mb:
        x, m = (b, ma) if ma else (a, mb)
        if mono.get(x.id):
            raise LawError(f"{n.where}: [eq. {n.label or '-'}] a product of two tunables; a tunable enters as "
                           "c k, c k^2 or c / k times a signal")
        _mul_gain(F, g, n, x, m, fr, tun_decl, emit, mag)
        return
    fa, fb = F.frac[a.id], F.frac[b.id]
    fr = min(fr, fa + fb)
    # a shift of 30 or 31 becomes 32 (the high word, rounded: one multiply and an add on the M4) where
    # the result gives up at most 2 bits and keeps 2^20 over its range
    if 0 < 32 - (fa + fb - fr) <= 2 and mag(n) * 2.0**(fa + fb - 32) >= 2**20:
        fr = fa + fb - 32
    (pa, ca), (pb, cb) = V[a.id], V[b.id]
    emit(n, f"_r({pa} * {pb}, {fa + fb - fr})", f"abcq_mul_q_fit({ca}, {cb}, {fa + fb - fr})", fr)
    E[n.id] = mag(a) * E[b.id] + mag(b) * E[a.id] + E[a.id] * E[b.id] + 2.0**-(fr + 1)


def _mul_const(F, g, n, x, c, fr, emit, mag) -> None:
    E, V = F.err, F.var
    fa = F.frac[x.id]
    px, cx = V[x.id]
    if c == 1.0 or c == -1.0:
        s = "-" if c < 0 else ""
        emit(n, f"{s}{px}", f"{s}{cx}", fa)
        E[n.id] = E[x.id]
        return
    fc = min(_const_frac(c), 62 - fa + fr)
    if fa + fc < fr:
        fr = fa + fc
    # a shift of 32 is one multiply (the high word, rounded) on the M4: take it where the constant keeps
    # 2^23 and the result gives up at most 2 bits
    for drop in range(3):
        f32 = 32 - fa + fr - drop
        if 0 <= f32 <= fc and abs(c) * 2.0**f32 >= 2**23:
            fc, fr = f32, fr - drop
            break
    k = _q(c, fc)
    sh = fa + fc - fr
    F.scaled[n.id] = (x.id, abs(k) * 2.0**-fc)
    emit(n, f"_r({px} * {k}, {sh})", f"abcq_mul_q_fit({cx}, {fx_c_int(k)}, {sh})", fr)
    E[n.id] = mag(x) * abs(k * 2.0**-fc - c) + abs(c) * E[x.id] + 2.0**-(fr + 1) if sh else \
        mag(x) * abs(k * 2.0**-fc - c) + abs(c) * E[x.id]


def _mul_gain(F, g, n, x, m, fr, tun_decl, emit, mag) -> None:
    """x times the run-time constant c k^p of tunable k."""
    E, V = F.err, F.var
    name, power, factor = m
    if power not in (1, 2, -1):
        raise LawError(f"{n.where}: [eq. {n.label or '-'}] tunable {name} to the power {power}; a tunable enters "
                       "as c k, c k^2 or c / k")
    d = tun_decl[name]
    lo, hi = d.box
    if power == -1 and not lo > 0:
        raise LawError(f"{d.where}: tunable {name} is divided by, so its box must stay > 0; raise [tunable] {name}'s "
                       "low end")
    neg = factor < 0
    f = abs(factor)
    key = f"{name.upper()}_{'P' if power == 1 else 'SQ' if power == 2 else 'INV'}_{len(F.gains)}"
    ext_b = fx.f32_bits_of(lo if power == -1 else hi)
    vmax = f * fx.f32_value(ext_b) ** power
    cq, fcq = fx.factor_q(f)
    frac = _const_frac(vmax)
    fa = F.frac[x.id]
    frac = min(frac, 62 - fa + fr)
    vmin = f * fx.f32_value(fx.f32_bits_of(hi if power == -1 else lo)) ** power
    for drop in range(3):       # a shift of 32: one multiply on the M4, if the gain keeps 2^20 over its box
        f32 = 32 - fa + fr - drop
        if 0 <= f32 <= frac and vmin * 2.0**f32 >= 2**20:
            frac, fr = f32, fr - drop
            break
    while True:
        qmax = fx.gain_q(ext_b, power, cq, fcq, frac)
        if qmax < I31 or frac == 0:
            break
        frac -= 1
    if qmax >= I31:
        raise LawError(f"{d.where}: tunable {name}: c k^p = {vmax:g} at the end of its box does not fit int32; "
                       "narrow [tunable] " + name)
    if power == -1:
        for b in (fx.f32_bits_of(lo), fx.f32_bits_of(hi)):
            xe = ((b >> 23) & 0xFF) - 150 if (b >> 23) & 0xFF else -149
            if not 0 <= frac - fcq - xe <= 32:
                raise LawError(f"{d.where}: tunable {name}: 1/{name} over its box needs a rescale of "
                               f"{frac - fcq - xe} bits (0..32); narrow [tunable] {name}")
    qdef = fx.gain_q(fx.f32_bits_of(d.value), power, cq, fcq, frac)
    G = Gain(key, name, power, f, frac, cq, fcq, qdef, qmax, f"{'-' if neg else ''}{f:.6g} {name}"
             f"{'' if power == 1 else '^2' if power == 2 else '^-1'}")
    F.gains[key] = G
    if fa + frac < fr:
        fr = fa + frac
    sh = fa + frac - fr
    s = "-" if neg else ""
    F.scaled[n.id] = (x.id, G.max_value)
    px, cx = V[x.id]
    emit(n, f"{s}_r({px} * K[{key!r}], {sh})", f"{s}abcq_mul_q_fit({cx}, GK({key}), {sh})", fr)
    # the gain's integer differs from c v^p (v the float32 value) by its rounding and c's (factor_q)
    gerr = 2.0**-(frac + 1) + vmax * 2.0**-30
    E[n.id] = mag(x) * gerr + G.max_value * E[x.id] + (2.0**-(fr + 1) if sh else 0.0)


