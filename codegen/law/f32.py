"""The float32 form of a traced law: the same graph in IEEE single precision, one statement per node,
printed twice (Python with numpy.float32 for the twin, C with float for the M4F's FPU, built with
-ffp-contract=off), so they are bit for bit the same (0 ulp).

Whole-number nodes (the inputs, round_int and what is computed from them and whole constants: the PWM
pulse, a flag) stay int32 in both; a whole number meeting a float is converted by IEEE rounding to
nearest, the same in numpy and in C (exact below 2^24).  Constants folded at trace time are rounded to float32 once; a tunable is read from the
run-time gains (its float32 value) in the node that uses it, so the twin and the C take the same
operations in the same order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass

import numpy as np

from .graph import LawError
from .ranges import analyse
from .trace import Graph

F32 = np.float32
_INFIX = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
_CMP = {"lt": "<", "le": "<=", "gt": ">", "ge": ">="}


def f32_bits(x) -> int:
    """The IEEE-754 binary32 bit pattern of x (as an unsigned int)."""
    return int(np.array([x], dtype=np.float32).view(np.uint32)[0])


def ulp_diff(a, b) -> int:
    """Distance in units in the last place between two float32 values (0 = identical bits; -0 = +0)."""
    def ordered(x):
        u = f32_bits(x)
        return u if u < 0x80000000 else 0x80000000 - u  # monotone map of the bit patterns
    return abs(ordered(a) - ordered(b))


def c_float(x: float) -> str:
    """A C float literal with the bits of float32(x) (hexadecimal)."""
    v = float(F32(x))
    if v == 0.0:
        return "-0.0f" if math.copysign(1.0, v) < 0 else "0.0f"
    return f"({v.hex()}f)" if v < 0 else f"{v.hex()}f"


# exp(-q), q >= 0, in float32 by one fixed sequence (a libm's expf differs in the last bit between
# implementations): q = n ln2 + r with |r| <= ln2/2, exp(-r) by its degree-7 Taylor polynomial
# (truncation below 6e-9 relative), times 2^-n built from its exponent bits; 0 from exp(-88) on.
EXP_LN2_HI = 0.693145751953125      # 0x3f317200: n LN2_HI is exact for n < 256
EXP_LN2_LO = 1.428606820309417e-06
EXP_INV_LN2 = 1.4426950408889634
EXP_COEFFS = tuple((-1.0) ** k / math.factorial(k) for k in range(7, -1, -1))   # c7 ... c0 (Horner order)
EXP_Q_MAX = 88.0


def exp_neg_f32(q):
    """exp(-q) for float32 q >= 0: the sequence of the C's abcf_exp_neg, operation for operation."""
    q = F32(q)
    if not q < F32(EXP_Q_MAX):
        return F32(0.0)
    n = int(q * F32(EXP_INV_LN2) + F32(0.5))     # q >= 0: truncation rounds half up
    if n > 126:
        return F32(0.0)
    fn = F32(n)
    r = (q - fn * F32(EXP_LN2_HI)) - fn * F32(EXP_LN2_LO)
    p = F32(EXP_COEFFS[0])
    for c in EXP_COEFFS[1:]:
        p = p * r + F32(c)
    return p * np.array([(127 - n) << 23], dtype=np.uint32).view(np.float32)[0]


def exp_neg_c() -> str:
    """The C of exp_neg_f32 (static inline abcf_exp_neg)."""
    poly = [f"    p = {c_float(EXP_COEFFS[0])};"] + [f"    p = p * r + {c_float(c)};" for c in EXP_COEFFS[1:]]
    return "\n".join([
        "static inline float abcf_exp_neg(float q)",
        "{",
        "    int32_t n;",
        "    float fn, r, p, s;",
        "    uint32_t b;",
        f"    if (!(q < {c_float(EXP_Q_MAX)})) {{",
        "        return 0.0f;",
        "    }",
        f"    n = (int32_t)(q * {c_float(EXP_INV_LN2)} + 0.5f);",
        "    if (n > 126) {",
        "        return 0.0f;",
        "    }",
        "    fn = (float)n;",
        f"    r = (q - fn * {c_float(EXP_LN2_HI)}) - fn * {c_float(EXP_LN2_LO)};",
        *poly,
        "    b = (uint32_t)(127 - n) << 23;   /* 2^-n */",
        "    memcpy(&s, &b, sizeof s);",
        "    return p * s;",
        "}",
    ])


@dataclass
class F32Law:
    """The float32 design of one law for one profile: statements, integer nodes, the struct."""

    g: Graph
    ranges: dict
    py: list = field(default_factory=list)
    c: list = field(default_factory=list)
    var: dict = field(default_factory=dict)        # node id -> (python, C)
    integer: dict = field(default_factory=dict)    # node id -> True for an int32 node
    where: dict = field(default_factory=dict)
    slots: tuple = ()

    @property
    def n_gains(self) -> int:
        return len(self.slots)


def design_f32(g: Graph) -> F32Law:
    rng, _ = analyse(g)          # the ranges: int32 nodes must fit, and conversions stay exact
    D = F32Law(g, rng)
    D.slots = tuple(d.name for d in g.tunables)
    pos = {n.id: i for i, n in enumerate(g.nodes)}
    V, I = D.var, D.integer

    def lit(nid: int, as_int: bool):
        c = g.const[nid]
        return (str(int(c)), str(int(c))) if as_int else (f"F({float(F32(c))!r})", c_float(c))

    def val(a, want_float: bool):
        """(python, C) of operand a as the op needs it: float32, or int32."""
        if a.id in g.const:
            return lit(a.id, not want_float and float(g.const[a.id]).is_integer())
        p, c = V[a.id]
        if want_float and I.get(a.id):
            lo, hi = rng[a.id]
            if max(abs(lo), abs(hi)) >= 2**31:    # pragma: no cover - int32 nodes are proved inside int32
                raise LawError(f"{a.where}: a whole number up to {max(abs(lo), abs(hi)):.6g} meets a float32 beyond "
                               "int32; narrow its range")
            # exact below 2^24; beyond, rounded once to nearest (IEEE), the same in numpy and in C
            return f"F({p})", f"(float){c}"
        return p, c

    def emit(n, py, c, is_int, ctype=None):
        t = f"t{pos[n.id]}"
        I[n.id] = is_int
        D.where[len(D.c)] = n
        D.py.append(f"{t} = {py}")
        D.c.append(f"{ctype or ('int32_t' if is_int else 'float')} {t} = {c};")
        V[n.id] = (t, t)

    slot = {s: i for i, s in enumerate(D.slots)}
    for n in g.nodes:
        if n.id in g.const:
            continue
        op, args = n.op, n.args
        if op == "input":
            V[n.id], I[n.id] = (n.name, n.name), True
            continue
        if op == "state":
            V[n.id], I[n.id] = (f"S[{n.name!r}]", f"st->{n.name}"), False
            continue
        if op == "started":
            V[n.id] = ("S['started']", "st->started")
            continue
        if op == "tun":
            V[n.id], I[n.id] = (f"T[{n.name!r}]", f"st->gains[{slot[n.name]}]"), False
            continue
        if op in ("ball", "share"):
            V[n.id], I[n.id] = V[args[0].id], False
            continue
        if op == "copy":
            a = args[0]
            if a.id in g.const:
                is_int = float(g.const[a.id]).is_integer()
                p, c = lit(a.id, is_int)
                emit(n, p, c, is_int)
            else:
                V[n.id], I[n.id] = V[a.id], I.get(a.id, False)
            continue
        vals = [a for a in (args[1:] if op == "select" else args)]
        all_int = all((g.const.get(a.id) is not None and float(g.const[a.id]).is_integer()) or I.get(a.id, False)
                      for a in vals) and op in ("add", "sub", "neg", "abs", "clip", "min", "max", "select")
        if op in _CMP:
            a, b = args
            fl = not (all((a.id in g.const and float(g.const[a.id]).is_integer()) or I.get(a.id, False)
                          for a in (a, b)))
            (pa, ca), (pb, cb) = val(a, fl), val(b, fl)
            emit(n, f"{pa} {_CMP[op]} {pb}", f"{ca} {_CMP[op]} {cb}", False, "int")
        elif op in ("and", "or", "not"):
            ps, cs = [V[a.id][0] for a in args], [V[a.id][1] for a in args]
            if op == "not":
                emit(n, f"not {ps[0]}", f"!{cs[0]}", False, "int")
            else:
                emit(n, f"({ps[0]} {op} {ps[1]})", f"({cs[0]} {'&&' if op == 'and' else '||'} {cs[1]})", False, "int")
        elif op in _INFIX:
            fl = not all_int or op in ("mul", "div")
            (pa, ca), (pb, cb) = val(args[0], fl), val(args[1], fl)
            emit(n, f"{pa} {_INFIX[op]} {pb}", f"{ca} {_INFIX[op]} {cb}", not fl)
        elif op == "neg":
            pa, ca = val(args[0], not all_int)
            emit(n, f"-{pa}", f"-{ca}", all_int)
        elif op == "abs":
            pa, ca = val(args[0], not all_int)
            emit(n, f"abs({pa})", f"({ca} < 0 ? -{ca} : {ca})", all_int)
        elif op in ("min", "max", "clip", "select"):
            fl = not all_int
            if op == "select":
                pc, cc = V[args[0].id]
                (pa, ca), (pb, cb) = val(args[1], fl), val(args[2], fl)
                emit(n, f"({pa} if {pc} else {pb})", f"({cc}) ? {ca} : {cb}", all_int)
            elif op == "clip":
                (px, cx), (pl, cl), (ph, ch) = (val(a, fl) for a in args)
                emit(n, f"({pl} if {px} < {pl} else {ph} if {px} > {ph} else {px})",
                     f"{cx} < {cl} ? {cl} : ({cx} > {ch} ? {ch} : {cx})", all_int)
            else:
                (pa, ca), (pb, cb) = val(args[0], fl), val(args[1], fl)
                s = "<" if op == "min" else ">"
                emit(n, f"({pa} if {pa} {s} {pb} else {pb})", f"{ca} {s} {cb} ? {ca} : {cb}", all_int)
        elif op == "sqrt":
            pa, ca = val(args[0], True)
            emit(n, f"np.sqrt({pa})", f"sqrtf({ca})", False)
        elif op == "expn":
            pa, ca = val(args[0], True)
            emit(n, f"_expn({pa})", f"abcf_exp_neg({ca})", False)
        elif op == "round":
            pa, ca = val(args[0], True)
            lo, hi = rng[n.id]
            if max(abs(lo), abs(hi)) >= 2**23:
                raise LawError(f"{n.where}: round_int of a float32 beyond 2^23; narrow its range")
            emit(n, f"math.floor({pa} + F(0.5))", f"abc_floor_i32({ca} + 0.5f)", True)
        else:  # pragma: no cover
            raise LawError(f"{n.where}: op {op} has no float32 lowering")
    from .fixed import _whole_pwm

    _whole_pwm(g, lambda nid: I.get(nid, False))
    return D


@dataclass(frozen=True)
class F32Field:
    name: str
    kind: str     # "int" | "uint" | "float" | "gains"
    doc: str
    unit: str = ""


def struct_fields_f32(D: F32Law) -> list[F32Field]:
    g = D.g
    out = [F32Field("started", "int", "0 until the first sample"),
           F32Field("sat_events", "uint", "always 0 (no saturating arithmetic in f32)"),
           F32Field("input_clamps", "uint", "inputs clamped to their ranges")]
    out += [F32Field(d.name, "float", d.doc or d.name, d.unit) for d in g.states]
    out += [F32Field(d.name, "int", d.doc or d.name, d.unit) for d in g.inputs]
    out += [F32Field(d.name, "int" if D.integer.get(d.node.id) else "float", d.doc or d.name, d.unit)
            for d in g.signals]
    out.append(F32Field("gains", "gains", "run-time gains: the tunables' float32 values"))
    return out


def _stores(D: F32Law, c: bool) -> list[str]:
    g = D.g
    out = []
    for d in g.states:
        src = d.next
        if src.id in g.const:
            v = c_float(g.const[src.id]) if c else f"F({float(F32(g.const[src.id]))!r})"
        else:
            p, cc = D.var[src.id]
            v = (f"(float){cc}" if c else f"F({p})") if D.integer.get(src.id) else (cc if c else p)
        out.append(f"st->{d.name} = {v};" if c else f"N[{d.name!r}] = {v}")
    for d in g.signals:
        p, cc = D.var[d.node.id]
        out.append(f"st->{d.name} = {cc};" if c else f"N[{d.name!r}] = {p}")
    return out


def twin_source_f32(D: F32Law) -> str:
    g = D.g
    ins = [d.name for d in g.inputs]
    out = [f"def step(S, {', '.join(i + '_raw' for i in ins)}, T):"]
    for d in g.inputs:
        out.append(f"    {d.name} = min(max({d.name}_raw, {int(d.lo)}), {int(d.hi)})")
    out.append("    clamps = " + " + ".join(f"int({i} != {i}_raw)" for i in ins))
    out += ["    " + s for s in D.py]
    out.append("    N = {'started': 1, 'sat_events': 0, 'input_clamps': S['input_clamps'] + clamps, "
               + ", ".join(f"{i!r}: {i}" for i in ins) + "}")
    out += ["    " + s for s in _stores(D, c=False)]
    out.append("    return N")
    return "\n".join(out) + "\n"


class F32Twin:
    """The Python twin of the generated float32 C: init() -> state, step(state, z_um, zd_um)."""

    name = "law_f32"

    def __init__(self, D: F32Law):
        self.D, self.g, self.d = D, D.g, D
        self.p = D.g.p
        ns = {"F": F32, "np": np, "math": math, "_expn": exp_neg_f32}
        with np.errstate(all="ignore"):
            exec(compile(twin_source_f32(D), f"<law {self.g.name} f32 twin>", "exec"), ns)
        self._step = ns["step"]
        self.fields = struct_fields_f32(D)
        State = getattr(D, "_state_type", None)
        if State is None:
            State = make_dataclass(f"{self.g.name.capitalize()}F32State",
                                   [(f.name, tuple if f.kind == "gains" else object) for f in self.fields],
                                   frozen=True, namespace={"as_dict": lambda s: {f: getattr(s, f) for f in
                                                                                s.__dataclass_fields__}})
            State.from_values = staticmethod(lambda d: State(**{k: tuple(float(x) for x in v) if isinstance(
                v, (list, tuple)) else v for k, v in d.items()}))
            D._state_type = State
        self.State = State
        from .emit import tunables_of

        self.tun = tunables_of(D)

    def init(self):
        vals = {}
        for f in self.fields:
            vals[f.name] = 0 if f.kind in ("int", "uint") else float(F32(0.0))
        for d in self.g.states:
            vals[d.name] = float(F32(d.init))
        vals["pwm"] = int(round(self.p.neutral_us))
        vals["gains"] = tuple(float(F32(self.g.law.decls[s].value)) for s in self.D.slots) or (0.0,)
        return self.State(**vals)

    def step(self, st, z_um: int, zd_um: int):
        S = {k: (F32(v) if isinstance(v, float) else v) for k, v in st.__dict__.items() if k != "gains"}
        T = {s: F32(st.gains[i]) for i, s in enumerate(self.D.slots)}
        with np.errstate(all="ignore"):
            N = self._step(S, z_um, zd_um, T)
        vals = {f.name: (float(N[f.name]) if f.kind == "float" else int(N[f.name])) for f in self.fields
                if f.kind != "gains"}
        vals["gains"] = st.gains
        return self.State(**vals)

    @property
    def tunables(self) -> tuple:
        return self.tun

    def tunable_set(self, st, idx: int, value: float):
        from dataclasses import replace

        if not 0 <= idx < len(self.tun):
            return False, st
        v = float(F32(value))
        t = self.tun[idx]
        if not (v >= float(F32(t.lo)) and v <= float(F32(t.hi))):
            return False, st
        g = list(st.gains)
        g[self.D.slots.index(t.key)] = v + 0.0   # -0 -> +0
        return True, replace(st, gains=tuple(g))

    def tunable_get(self, st, idx: int) -> float:
        if not 0 <= idx < len(self.tun):
            return float("nan")
        return st.gains[self.D.slots.index(self.tun[idx].key)]


def c_context_f32(D: F32Law) -> dict:
    body = []
    for i, line in enumerate(D.c):
        n = D.where[i]
        tag = f"eq. {n.label}, " if n.label else ""
        body.append((line, f"{tag}{n.where.rsplit('/', 1)[-1]}"))
    return dict(body=body, stores=_stores(D, c=True), inputs=[(d.name, int(d.lo), int(d.hi)) for d in D.g.inputs])
