"""The fixed-point form of a traced law: a Q format per node, the integer step as one list of
statements that is printed twice (Python for the twin, C for the firmware), and a sound per-step
round-off bound.

Every signal is an int32 X standing for X 2^-f; f comes from the node's analysed range with a
headroom of MARGIN (codegen/fixedpoint.py format_for_range).  Each op is lowered so that it is exact
but for one rounding (half up, as shr_round), and its result is proved to fit its format from the
range plus the round-off bound: so no operation of the step can saturate and every one is plain
integer arithmetic (sat_events stays 0; a proof that fails refuses the profile, naming the node).
A tunable enters only as a monomial c k^p (p = 1, 2, -1) times a signal: a run-time constant that
abc_tunable_set derives from the float32 value (fixedpoint.gain_q, abcq_gain), with its format
chosen over the tunable's whole box.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .. import fixedpoint as fx
from .graph import LawError, Node
from .ranges import analyse
from .trace import Graph
from .dot import ball_bound, ball_error, dot_chains, dot_fits, lower_dot, lower_root
from .prove import Overflow as _Overflow, prove as _prove
from .mul import I31, Gain, _const_frac, _q, fx_c_int, lower_mul  # noqa: F401  (Gain: the constants' type)

MARGIN = 1.25


def _frac(lo: float, hi: float, n: Node, max_frac: int = 30) -> int:
    try:
        return fx.format_for_range(lo, hi, margin=MARGIN, max_frac=max_frac).frac_bits
    except ValueError:
        raise LawError(f"{n.where}: [eq. {n.label or '-'}] range [{lo:.6g}, {hi:.6g}] does not fit int32 even "
                       "with 0 fraction bits; narrow the ranges that set it (the inputs', a [tunable] box)") from None


#: Fraction bits of the shared uint16 exp(-x) tables (exp(0) = 2^15 fits a uint16).
_EXP_Q = 15

@dataclass
class FixedLaw:
    """The fixed-point design of one law for one profile: formats, statements, gains, bounds."""

    g: Graph
    ranges: dict
    frac: dict = field(default_factory=dict)        # node id -> fraction bits (None: a condition)
    err: dict = field(default_factory=dict)         # node id -> round-off bound, real units
    py: list = field(default_factory=list)          # the twin's statements
    c: list = field(default_factory=list)           # the C statements (same order)
    var: dict = field(default_factory=dict)         # node id -> (python expr, C expr)
    where: dict = field(default_factory=dict)       # C statement index -> node (file:line, label)
    gains: dict = field(default_factory=dict)       # name -> Gain
    slots: tuple = ()                               # the tunables, st->gains[0 ..]
    stored: list = field(default_factory=list)      # (field name, node id, frac, integer) of the struct
    ops: dict = field(default_factory=dict)         # op counts (plain; saturating: 0)
    tables: dict = field(default_factory=dict)      # key -> (C name, exp(-x) table, C type): exp_neg
    bound: dict = field(default_factory=dict)       # node id -> (LO, HI): the integer is clamped there
    divisor_floor: dict = field(default_factory=dict)   # div node id -> a lower bound of |its integer divisor|
    dots: dict = field(default_factory=dict)        # sum node id -> its products' operands (codegen/law/dot.py)
    root_pre: dict = field(default_factory=dict)    # root node id -> {operand id: its rounding shift}
    scaled: dict = field(default_factory=dict)      # product by a constant or gain -> (operand id, its max |value|)

    @property
    def n_gains(self) -> int:
        return len(self.slots) + len(self.gains)

    def fmt(self, name: str) -> int:
        d = self.g.law.decls[name]
        return self.frac[d.node.id]


def _monomial(g: Graph, n: Node, memo: dict):
    """(tunable name, power, factor) if n is c k^p of one tunable k and constants, else None."""
    if n.id in memo:
        return memo[n.id]
    r = None
    if n.op == "tun":
        r = (n.name, 1, 1.0)
    elif n.op == "copy":
        r = _monomial(g, n.args[0], memo)
    elif n.op == "neg":
        m = _monomial(g, n.args[0], memo)
        r = m and (m[0], m[1], -m[2])
    elif n.op in ("mul", "div") and len(n.args) == 2:
        a, b = n.args
        ma, mb = _monomial(g, a, memo), _monomial(g, b, memo)
        ca, cb = g.const.get(a.id), g.const.get(b.id)
        if n.op == "mul":
            if ma and cb is not None:
                r = (ma[0], ma[1], ma[2] * cb)
            elif mb and ca is not None:
                r = (mb[0], mb[1], mb[2] * ca)
            elif ma and mb and ma[0] == mb[0]:
                r = (ma[0], ma[1] + mb[1], ma[2] * mb[2])
        else:
            if ma and cb is not None and cb != 0.0:
                r = (ma[0], ma[1], ma[2] / cb)
            elif mb and ca is not None:
                r = (mb[0], -mb[1], ca / mb[2])
    memo[n.id] = r
    return r


def design(g: Graph) -> FixedLaw:
    """Ranges, formats, the integer statements and the round-off bounds of `g`; LawError when a
    format cannot be proved.  A node whose format the proof refuses (its range fits with the headroom,
    its round-off does not) is given one fraction bit less and the design redone, up to 8 bits a node."""
    rng, acc = analyse(g)
    demote: dict = {}
    last = ""
    for _ in range(64):
        try:
            return _design(g, rng, acc, demote)
        except _Overflow as e:
            if demote.get(e.nid, 0) >= 8:
                raise LawError(str(e)) from None
            demote[e.nid] = demote.get(e.nid, 0) + 1
            last = str(e)
    raise LawError(last)  # pragma: no cover - 64 rounds of demotions


def _design(g: Graph, rng: dict, acc: dict, demote: dict) -> FixedLaw:
    F = FixedLaw(g, rng)
    F.slots = tuple(d.name for d in g.tunables)
    tun_decl = {d.name: d for d in g.tunables}
    memo: dict = {}
    mono = {n.id: _monomial(g, n, memo) for n in g.nodes}
    integer = {}
    pos = {n.id: i for i, n in enumerate(g.nodes)}
    P, C, V, E, R = F.py, F.c, F.var, F.err, rng

    def emit(n: Node, py: str, c: str, frac, is_int: bool = False, ctype: str = "int32_t"):
        F.frac[n.id] = frac
        integer[n.id] = is_int
        F.where[len(C)] = n
        t = f"t{pos[n.id]}"        # by position in the step: the same names whatever was traced before
        P.append(f"{t} = {py}")
        C.append(f"{ctype} {t} = {c};")
        V[n.id] = (t, t)
        F.ops[n.op] = F.ops.get(n.op, 0) + 1

    def conv(a: Node, to: int) -> tuple[str, str]:
        """a in format `to` (exact upward, rounded downward); constants exactly rounded."""
        if a.id in g.const:
            q = _q(g.const[a.id], to)
            return str(q), fx_c_int(q)
        fa = F.frac[a.id]
        pa, ca = V[a.id]
        if fa == to:
            return pa, ca
        if to > fa:
            return f"({pa} << {to - fa})", f"({ca} * (int32_t){1 << (to - fa)})"
        return f"_r({pa}, {fa - to})", f"abcq_shr_round32({ca}, {fa - to})"

    def wide(a: Node, w: int) -> tuple[str, str]:
        """a in format w as an int64 expression (exact: w >= the operand's format)."""
        if a.id in g.const:
            q = _q(g.const[a.id], w)
            return str(q), f"(int64_t){fx_c_int(q)}"
        fa = F.frac[a.id]
        pa, ca = V[a.id]
        if w == fa:
            return pa, f"(int64_t){ca}"
        return f"({pa} << {w - fa})", f"((int64_t){ca} * {1 << (w - fa)})"

    def own_frac(n: Node) -> int:
        lo, hi = R[n.id]
        f = _frac(lo, hi, n)
        return max(0, min(f, pref.get(n.id, f)) - demote.get(n.id, 0))

    # a product or quotient used once, by a sum: computed straight in the sum's format (one rounding,
    # not two, and no rescale)
    pref: dict = {}
    for n in g.nodes:
        if n.op in ("add", "sub") and n.id in R and n.id not in g.const:
            try:
                fn = _frac(*R[n.id], n)
            except LawError:      # a partial sum of a norm (codegen/law/dot.py) needs no int32 format
                continue
            for a in n.args:
                if a.op in ("mul", "div") and a.id not in g.const and g.uses.get(a.id, 0) == 1:
                    pref[a.id] = min(pref.get(a.id, 99), fn)

    def cerr(a: Node, f: int) -> float:
        """The representation error of constant a in format f (0 for a signal)."""
        if a.id not in g.const:
            return E[a.id]
        c = g.const[a.id]
        return abs(_q(c, f) * 2.0**-f - c)

    def mag(a: Node) -> float:
        lo, hi = R[a.id]
        return max(abs(lo), abs(hi))

    def fits(a: Node, f: int) -> bool:
        """a's whole range (with its round-off and headroom) fits int32 in format f."""
        return (mag(a) + E.get(a.id, 0.0) + acc.get(a.id, (0.0,))[0]) * MARGIN * 2.0**f < I31

    fused, inner, roots = dot_chains(g, mono)
    chain_of = {i: top for top, (_, ids) in fused.items() for i in ids}
    root_tops = set(roots.values())
    take: dict = {}      # top id -> fused or not: decided at the chain's first node, its operands lowered

    def fuse(top: int) -> bool:
        if top not in take:
            pairs = fused[top][0]
            lowered = all(a.id in F.frac and b.id in F.frac for a, b in pairs)
            take[top] = lowered and (top in root_tops or dot_fits(F, pairs, mag))
        return take[top]

    for n in g.nodes:
        if n.id in g.const or n.op in ("param",) or (n.id in inner and fuse(chain_of[n.id])):
            continue
        op, args = n.op, n.args
        if n.id in fused and fuse(n.id):
            lower_dot(F, n, fused[n.id][0], own_frac(n), emit, mag)
            continue
        if n.id in roots and fuse(roots[n.id]):
            lower_root(F, n, roots[n.id], fused[roots[n.id]][0], own_frac(n), emit, mag)
            continue
        if mono.get(n.id) and op != "tun":
            continue            # a run-time gain: lowered where a signal is multiplied by it
        if op == "tun":
            continue
        if op == "input":
            F.frac[n.id], integer[n.id], E[n.id] = 0, True, 0.0
            V[n.id] = (n.name, n.name)
            continue
        if op == "state":
            F.frac[n.id] = own_frac(n)
            integer[n.id], E[n.id] = False, 0.0
            V[n.id] = (f"S[{n.name!r}]", f"st->{n.name}")
            continue
        if op == "started":
            F.frac[n.id], E[n.id] = None, 0.0
            V[n.id] = ("S['started']", "st->started")
            continue
        if op in ("ball", "share"):
            # the exact value lies in [-R, R] (ball) or [0, 1] (share): the integer is clamped there too,
            # so its bound is known whatever the round-off (a no-op in exact arithmetic)
            a = args[0]
            f = F.frac[a.id]
            lim = abs(g.const[args[1].id]) if op == "ball" else 1.0
            B = ball_bound(F, g, n, mag) if op == "ball" else None
            lip = ball_error(F, g, n, mag) if op == "ball" else None
            e_a = E[a.id] if lip is None else min(E[a.id], lip)
            if B is not None and B * 2.0**f < I31:     # bounded without a clamp: no statement
                F.frac[n.id], integer[n.id], V[n.id] = f, False, V[a.id]
                F.bound[n.id] = (-math.ceil(B * 2.0**f), math.ceil(B * 2.0**f))
                E[n.id] = min(e_a, lim + B)
                continue
            HI = min(_q(lim, f), I31)
            LO = -HI if op == "ball" else 0
            pa, ca = V[a.id]
            emit(n, f"_clamp({pa}, {LO}, {HI})", f"clamp32({ca}, {fx_c_int(LO)}, {fx_c_int(HI)})", f)
            F.bound[n.id] = (LO, HI)
            e_in = e_a
            if op == "share":            # w / d, d = max(sum, floor): (E_w + E_d) / floor, w / d <= 1
                w, rec = a.args
                d = rec.args[1]
                fl = min(g.const[x.id] for x in d.args if x.id in g.const)
                fl -= 2.0**-(F.frac[d.id] + 1)
                rho_d = 2.0**-(F.frac[rec.id] + 1)
                e_in = min(e_in, (E[w.id] + E[d.id]) / fl + (1.0 + E[w.id]) * rho_d + 2.0**-(f + 1))
            E[n.id] = min(e_in, (HI - LO) * 2.0**-f + abs(HI * 2.0**-f - lim))
            continue
        if op == "copy":
            a = args[0]
            if a.id in g.const:
                f = 0 if float(g.const[a.id]).is_integer() else _const_frac(g.const[a.id], 30)
                q = _q(g.const[a.id], f)
                emit(n, str(q), fx_c_int(q), f, f == 0)
                E[n.id] = cerr(a, f)
            else:
                F.frac[n.id], integer[n.id], E[n.id] = F.frac[a.id], integer.get(a.id, False), E[a.id]
                V[n.id] = V[a.id]
            continue
        isint = _is_integer(g, n, integer)
        if op in ("lt", "le", "gt", "ge"):
            a, b = args
            if a.id in g.const:       # c < x  ->  x > c
                a, b = b, a
                op = {"lt": "gt", "le": "ge", "gt": "lt", "ge": "le"}[op]
            sym = {"lt": "<", "le": "<=", "gt": ">", "ge": ">="}[op]
            if b.id in g.const:
                fa = F.frac[a.id]
                t = g.const[b.id] * 2.0**fa
                # exact: x < c <=> X < ceil(c 2^f); x <= c <=> X <= floor(c 2^f)
                k = math.ceil(t) if op in ("lt", "ge") else math.floor(t)
                emit(n, f"{V[a.id][0]} {sym} {k}", f"{V[a.id][1]} {sym} {fx_c_int(k)}", None, ctype="int")
            else:
                w = max(F.frac[a.id], F.frac[b.id])
                (pa, ca), (pb, cb) = wide(a, w), wide(b, w)
                emit(n, f"{pa} {sym} {pb}", f"{ca} {sym} {cb}", None, ctype="int")
            E[n.id] = 0.0
            continue
        if op in ("and", "or", "not"):
            p_ = [V[a.id][0] for a in args]
            c_ = [V[a.id][1] for a in args]
            if op == "not":
                emit(n, f"not {p_[0]}", f"!{c_[0]}", None, ctype="int")
            else:
                emit(n, f"({p_[0]} {op} {p_[1]})", f"({c_[0]} {'&&' if op == 'and' else '||'} {c_[1]})", None,
                     ctype="int")
            E[n.id] = 0.0
            continue
        fr = 0 if isint else own_frac(n)
        if op in ("add", "sub"):
            a, b = args
            s = "+" if op == "add" else "-"
            fa = F.frac.get(a.id, fr) if a.id not in g.const else fr
            fb = F.frac.get(b.id, fr) if b.id not in g.const else fr
            if fa == fb == fr or all(x.id in g.const or fits(x, fr) for x in (a, b)):
                # int32: each operand in the result's format (exact upward, one rounding downward)
                (pa, ca), (pb, cb) = conv(a, fr), conv(b, fr)
                emit(n, f"{pa} {s} {pb}", f"{ca} {s} {cb}", fr, isint)
                E[n.id] = sum(cerr(x, fr) + (2.0**-(fr + 1) if x.id not in g.const and F.frac[x.id] > fr else 0.0)
                              for x in (a, b))
            else:
                w = max(fa, fb, fr)
                (pa, ca), (pb, cb) = wide(a, w), wide(b, w)
                if w == fr:
                    emit(n, f"{pa} {s} {pb}", f"(int32_t)({ca} {s} {cb})", fr, isint)
                    E[n.id] = cerr(a, w) + cerr(b, w)
                else:
                    emit(n, f"_r({pa} {s} {pb}, {w - fr})", f"(int32_t)abcq_shr_round62({ca} {s} {cb}, {w - fr})",
                         fr, isint)
                    E[n.id] = cerr(a, w) + cerr(b, w) + 2.0**-(fr + 1)
        elif op == "neg":
            a = args[0]
            F.frac[n.id] = F.frac[a.id]
            emit(n, f"-{V[a.id][0]}", f"-{V[a.id][1]}", F.frac[a.id], integer.get(a.id, False))
            E[n.id] = E[a.id]
        elif op == "abs":
            a = args[0]
            pa, ca = V[a.id]
            emit(n, f"abs({pa})", f"({ca} < 0 ? -{ca} : {ca})", F.frac[a.id], integer.get(a.id, False))
            E[n.id] = E[a.id]
        elif op in ("mul", "div"):
            lower_mul(F, g, n, op, fr, mono, tun_decl, emit, mag)
        elif op == "clip":
            x, lo, hi = args
            fx_ = F.frac[x.id]
            LO, HI = _q(g.const[lo.id], fx_), _q(g.const[hi.id], fx_)
            LO, HI = max(LO, -I31), min(HI, I31)
            px, cx = V[x.id]
            emit(n, f"_clamp({px}, {LO}, {HI})", f"clamp32({cx}, {fx_c_int(LO)}, {fx_c_int(HI)})", fx_,
                 integer.get(x.id, False))
            F.bound[n.id] = (LO, HI)
            q = max(cerr(lo, fx_), cerr(hi, fx_))
            # both the exact and the integer value lie in [lo, hi] (up to the limits' rounding)
            E[n.id] = min(E[x.id], g.const[hi.id] - g.const[lo.id]) + q
        elif op in ("min", "max", "select"):
            if op == "select":
                cnd, a, b = args
                pc, cc = V[cnd.id]
            else:
                a, b = args
                w = max(F.frac.get(a.id, 0), F.frac.get(b.id, 0))
                (pa, ca), (pb, cb) = wide(a, w), wide(b, w)
                sym = "<" if op == "min" else ">"
                pc, cc = f"{pa} {sym} {pb}", f"{ca} {sym} {cb}"
            (pa, ca), (pb, cb) = conv(a, fr), conv(b, fr)
            emit(n, f"({pa} if {pc} else {pb})", f"({cc}) ? {ca} : {cb}", fr, isint)
            ea = cerr(a, fr) + (2.0**-(fr + 1) if a.id not in g.const and F.frac[a.id] > fr else 0.0)
            eb = cerr(b, fr) + (2.0**-(fr + 1) if b.id not in g.const and F.frac[b.id] > fr else 0.0)
            E[n.id] = max(ea, eb)
        elif op == "round":
            x = args[0]
            fx_ = F.frac[x.id]
            px, cx = V[x.id]
            emit(n, f"_r({px}, {fx_})" if fx_ else px, f"abcq_shr_round32({cx}, {fx_})" if fx_ else cx, 0, True)
            E[n.id] = E[x.id] + 1.0   # the exact value may round the other way: |round a - round b| <= |a - b| + 1
        elif op == "expn":
            x = args[0]
            lo, hi = R[x.id]
            f = min(30, _frac(0.0, hi, x), F.frac[x.id] + 30)
            k = max(0, f - 5)                    # breakpoints 1/32 apart in x (coarser when f < 5)
            px, cx = conv(x, f)
            conv_err = 2.0**-(f + 1) if F.frac[x.id] > f else 0.0
            n_pts = int(math.ceil(hi * 2.0**f / 2**k)) + 2
            if lo >= 0 and f >= _EXP_Q:
                # one uint16 table of exp(-i h) in Q15 for every use on the same grid h: the table's
                # rounding (2^-16) is well under the interpolation's h^2/8 = 1.2e-4 at h = 1/32, and a
                # use in Q(f) reads it shifted left by f - 15 (abcq_interp_u16, exact against the twin)
                kq, s = k - f + _EXP_Q, f - _EXP_Q
                tab = list(fx.exp_neg_table(_EXP_Q, kq, n_pts))
                if 0 in tab:                     # past where exp(-x) rounds to 0, the table ends
                    tab = tab[:tab.index(0) + 1]
                key = ("u16", kq)
                old = F.tables.get(key)
                name = old[0] if old else f"abc_exp_tab{len(F.tables)}"
                if old is None or len(old[1]) < len(tab):
                    F.tables[key] = (name, tuple(tab), "uint16_t")
                m = len(tab)
                emit(n, f"_interp16({name}, {m}, {px}, {k}, {s})", f"abcq_interp_u16({name}, {m}, {cx}, {k}, {s})", f)
                table_err = fx.exp_neg_table_error([v << s for v in tab], f, k)
            else:
                tab = list(fx.exp_neg_table(f, k, n_pts))
                if 0 in tab:
                    tab = tab[:tab.index(0) + 1]
                key = (f, k, len(tab))
                if key not in F.tables:
                    F.tables[key] = (f"abc_exp_tab{len(F.tables)}", tuple(tab), "int32_t")
                name = F.tables[key][0]
                emit(n, f"_interp({name}, {px}, {k})", f"abcq_interp_u({name}, {len(tab)}, {cx}, {k})", f)
                table_err = fx.exp_neg_max_error(f, k, len(tab))
            # the table's own error (interpolation and rounding, past its end, plus one LSB: the error
            # scan subsamples large tables), and the input's through the slope exp(-lo) <= 1
            E[n.id] = (E[x.id] + conv_err) * math.exp(-lo) + table_err + 2.0**-f
        elif op == "sqrt":
            x = args[0]
            fx_ = F.frac[x.id]
            fr = min(fr, (fx_ + 62 - max(1, math.ceil(math.log2(mag(x) * 2**fx_ + 1)))) // 2 + fx_ // 2)
            k = 2 * fr - fx_
            if k < 0:
                fr, k = (fx_ + 1) // 2, 2 * ((fx_ + 1) // 2) - fx_
            px, cx = V[x.id]
            emit(n, f"_isqrt({px} << {k})", f"(int32_t)abcq_isqrt64((uint64_t){cx} << {k})", fr)
            lo = R[x.id][0]
            ex = E[x.id]
            E[n.id] = (ex / (2.0 * math.sqrt(lo)) if lo > 0 else math.sqrt(ex)) + 2.0**-fr
        else:  # pragma: no cover
            raise LawError(f"{n.where}: op {op} has no fixed-point lowering")
    _whole_pwm(g, lambda nid: integer.get(nid, False) and F.frac.get(nid) == 0)
    _prove(F, g, acc)
    _store(F, g)
    return F


def _whole_pwm(g: Graph, is_int) -> None:
    """The firmware writes the law's pwm signal to the ESC as µs: it must be a whole number."""
    d = g.law.decls["pwm"]
    if not is_int(d.node.id):
        raise LawError(f"{d.where}: pwm must be a whole number of µs: round it (round_int), e.g. "
                       "neutral + clip(round_int(u), lo, hi)")


def _is_integer(g: Graph, n: Node, integer: dict) -> bool:
    if n.op == "round":
        return True
    if n.op not in ("add", "sub", "neg", "clip", "select", "min", "max", "abs", "copy"):
        return False
    vals = n.args[1:] if n.op == "select" else n.args
    for a in vals:
        if a.id in g.const:
            if not float(g.const[a.id]).is_integer():
                return False
        elif not integer.get(a.id, False):
            return False
    return True


def _store(F: FixedLaw, g: Graph) -> None:
    """The struct's law fields: the states (in their formats), then the named signals."""
    for d in g.states:
        F.stored.append((d.name, d.node.id, F.frac[d.node.id], False, "state"))
    for d in g.signals:
        nid = d.node.id
        if d.node.id in g.const:
            raise LawError(f"{d.where}: signal {d.name} is a constant; store it as a parameter instead")
        f = F.frac.get(nid)
        F.stored.append((d.name, nid, 0 if f is None else f, f is None, "signal"))
