"""The fixed-point law's two printings: the Python twin (integers) and the C step (the generic
templates law_*.j2), from the one statement list of codegen/law/fixed.py, so they cannot differ.

The state struct: started, sat_events, input_clamps, the law's states, the inputs after the
clamp, the law's named signals, then the run-time gains (the tunables' float32 bits, then the
constants derived from them).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, make_dataclass, replace

from .. import fixedpoint as fx
from .fixed import FixedLaw, fx_c_int

#: the fields every law's struct starts with (the application and the host port read them)
HEAD = ("started", "sat_events", "input_clamps")


@dataclass(frozen=True)
class StructField:
    name: str
    kind: str        # "int" | "uint" | "sig" (a Q value) | "gains"
    frac: int | None
    doc: str
    unit: str = ""

    def ctype(self) -> str:
        return "uint32_t" if self.kind == "uint" else "int32_t"


def struct_fields(F: FixedLaw) -> list[StructField]:
    g = F.g
    out = [StructField("started", "int", None, "0 until the first sample"),
           StructField("sat_events", "uint", None, "arithmetic saturation events (0: every operation is proved)"),
           StructField("input_clamps", "uint", None, "inputs clamped to their ranges")]
    for name, nid, frac, is_int, kind in F.stored:
        if kind == "state":
            d = g.law.decls[name]
            out.append(StructField(name, "sig", frac, d.doc or name, d.unit))
    for d in g.inputs:
        out.append(StructField(d.name, "int", 0, d.doc or d.name, d.unit))
    for name, nid, frac, is_int, kind in F.stored:
        if kind == "signal":
            d = g.law.decls[name]
            integer = frac == 0
            out.append(StructField(name, "int" if integer else "sig", frac, d.doc or name, d.unit))
    out.append(StructField("gains", "gains", None, "run-time gains: the tunables' float32 bits, then the constants "
                                                   "derived from them (ABC_G_* in abc_config.h)"))
    return out


def _stores(F: FixedLaw, c: bool) -> list[str]:
    """The statements that store the step's results: each state's next value in the state's format,
    each signal as it is (Python for the twin, C for abc_step)."""
    g = F.g
    lines = []
    for name, nid, frac, is_int, kind in F.stored:
        dst = f"st->{name}" if c else f"N[{name!r}]"
        if kind != "state":
            v = F.var[nid][1 if c else 0]
            lines.append(f"{dst} = (int32_t)({v});" if c else f"{dst} = int({v})")
            continue
        src = g.law.decls[name].next
        f_src = F.frac[src.id]
        v = F.var[src.id][1 if c else 0]
        if src.id in g.const:
            q = int(round(g.const[src.id] * 2 ** frac))
            expr = fx_c_int(q) if c else str(q)
        elif f_src == frac:
            expr = v
        elif frac > f_src:
            expr = f"{v} * (int32_t){1 << (frac - f_src)}" if c else f"{v} << {frac - f_src}"
        else:
            expr = f"abcq_shr_round32({v}, {f_src - frac})" if c else f"_r({v}, {f_src - frac})"
        lines.append(f"{dst} = {expr};" if c else f"{dst} = {expr}")
    return lines


def twin_source(F: FixedLaw, all_values: bool = False) -> str:
    """The twin's step as Python source; `all_values`: it returns every statement's value as well
    ({node id: value}, for the round-off check)."""
    g = F.g
    ins = [d.name for d in g.inputs]
    out = [f"def step(S, {', '.join(i + '_raw' for i in ins)}, K):"]
    for d in g.inputs:
        out.append(f"    {d.name} = _clamp({d.name}_raw, {int(d.lo)}, {int(d.hi)})")
    out.append("    clamps = " + " + ".join(f"({d.name} != {d.name}_raw)" for d in g.inputs))
    out += ["    " + s for s in F.py]
    out.append("    N = {'started': 1, 'sat_events': S['sat_events'], 'input_clamps': S['input_clamps'] + clamps, "
               + ", ".join(f"{i!r}: {i}" for i in ins) + "}")
    out += ["    " + s for s in _stores(F, c=False)]
    if all_values:
        ids = [F.where[i].id for i in range(len(F.py))]
        out.append("    return N, {" + ", ".join(f"{i}: {F.var[i][0]}" for i in ids) + "}")
    else:
        out.append("    return N")
    return "\n".join(out) + "\n"


def _r(x: int, n: int) -> int:
    if n == 0:
        return x
    t = x >> (n - 1)
    return (t >> 1) + (t & 1)


def _clamp(x: int, lo: int, hi: int) -> int:
    return lo if x < lo else hi if x > hi else x


def _div(num: int, den: int, n: int) -> int:
    mag = (abs(num) << n) + (den >> 1)
    q = mag // den
    return -q if num < 0 else q


def _interp(table: tuple, x: int, k: int) -> int:
    """abcq_interp_u: linear interpolation in a table sampled at i 2^k."""
    if x < 0:
        return table[0]
    i = x >> k
    if i >= len(table) - 1:
        return table[-1]
    f = x & ((1 << k) - 1)
    return table[i] + _r((table[i + 1] - table[i]) * f, k)


def _interp16(table: tuple, n: int, x: int, k: int, s: int) -> int:
    """abcq_interp_u16: _interp on table[:n] << s, for x >= 0."""
    i = x >> k
    if i >= n - 1:
        return table[n - 1] << s
    f = x & ((1 << k) - 1)
    return (table[i] << s) + _r(((table[i + 1] - table[i]) << s) * f, k)


RUNTIME = {"_r": _r, "_clamp": _clamp, "_div": _div, "_isqrt": fx.isqrt64, "_interp": _interp,
           "_interp16": _interp16}


def _namespace(F: FixedLaw) -> dict:
    """The twin's globals: the runtime and the law's tables."""
    return {**RUNTIME, **{name: tab for name, tab, _ in F.tables.values()}}


def _as_dict(self) -> dict:
    return {f.name: getattr(self, f.name) for f in fields(self)}


def state_type(F: FixedLaw):
    """The twin's state type for this design (one class per design, so that states of the twin and
    of the C build compare equal field by field)."""
    State = getattr(F, "_state_type", None)
    if State is None:
        State = make_dataclass(f"{F.g.name.capitalize()}FState",
                               [(f.name, tuple if f.kind == "gains" else int) for f in struct_fields(F)],
                               frozen=True, namespace={"as_dict": _as_dict})
        State.from_values = staticmethod(
            lambda d: State(**{k: tuple(v) if isinstance(v, (list, tuple)) else int(v) for k, v in d.items()}))
        F._state_type = State
    return State


class FixedTwin:
    """The Python twin of the generated fixed-point C: init() -> state, step(state, z_um, zd_um)."""

    name = "law_fixed"

    def __init__(self, F: FixedLaw):
        self.F, self.g = F, F.g
        self.p = F.g.p
        self.d = F
        ns = _namespace(F)
        exec(compile(twin_source(F), f"<law {self.g.name} fixed twin>", "exec"), ns)
        self._step = ns["step"]
        self.fields = struct_fields(F)
        self.State = state_type(F)
        self._k_cache: dict = {}
        self.tun = tunables_of(F)

    # ---- run-time gains ---------------------------------------------------------------------
    def default_bits(self) -> tuple:
        return tuple(fx.f32_bits_of(self.g.law.decls[s].value) for s in self.F.slots)

    def gains_vector(self, bits: tuple) -> tuple:
        F = self.F
        derived = tuple(fx.gain_q(bits[F.slots.index(G.source)], G.power, G.cq, G.fc, G.frac)
                        for G in F.gains.values())
        out = tuple(b - (1 << 32) if b & 0x80000000 else b for b in bits) + derived
        return out or (0,)   # the struct's gains array has one element at least

    def _k(self, gains: tuple) -> dict:
        k = self._k_cache.get(gains)
        if k is None:
            n = len(self.F.slots)
            k = dict(zip(self.F.gains, gains[n:]))
            if len(self._k_cache) > 256:
                self._k_cache.clear()
            self._k_cache[gains] = k
        return k

    def init(self):
        vals = {f.name: 0 for f in self.fields}
        for d in self.g.states:
            vals[d.name] = int(round(d.init * 2 ** self.F.frac[d.node.id]))
        vals["gains"] = self.gains_vector(self.default_bits())
        vals["pwm"] = int(round(self.p.neutral_us))
        return self.State(**vals)

    def step(self, st, z_um: int, zd_um: int):
        S = st.__dict__
        N = self._step(S, z_um, zd_um, self._k(st.gains))
        N["gains"] = st.gains
        return self.State(**{f.name: N[f.name] for f in self.fields})

    # ---- tunables (the C API's behaviour) ------------------------------------------------------
    @property
    def tunables(self) -> tuple:
        return self.tun

    def tunable_set(self, st, idx: int, value: float):
        if not 0 <= idx < len(self.tun):
            return False, st
        t = self.tun[idx]
        b = fx.f32_bits_of(value)
        if not fx.f32_in_box(b, fx.f32_bits_of(t.lo), fx.f32_bits_of(t.hi)):
            return False, st
        if b == 0x80000000:
            b = 0
        n = len(self.F.slots)
        bits = [x & 0xFFFFFFFF for x in st.gains[:n]]
        bits[self.F.slots.index(t.key)] = b
        return True, replace(st, gains=self.gains_vector(tuple(bits)))

    def tunable_get(self, st, idx: int) -> float:
        if not 0 <= idx < len(self.tun):
            return float("nan")
        return fx.f32_value(st.gains[self.F.slots.index(self.tun[idx].key)])


def tunables_of(F: FixedLaw) -> tuple:
    """The law's tunables with a box, as codegen.profile.Tunable (key, param, lo, hi, default), in
    declaration order: abc_tunables[] and the parameter ids."""
    from ..profile import Tunable

    return tuple(Tunable(d.name, d.param_id, d.box[0], d.box[1], d.value) for d in F.g.tunables)


def c_context(F: FixedLaw) -> dict:
    """What the generic templates need of the law: the step's statements, the stores, formats, gains."""
    g = F.g
    body = []
    for i, line in enumerate(F.c):
        n = F.where[i]
        tag = f"eq. {n.label}" if n.label else ""
        loc = n.where.rsplit("/", 1)[-1]
        body.append((line, f"{tag + ', ' if tag else ''}{loc}"))
    formats = [(f.name, f.frac, f.unit, f.doc) for f in struct_fields(F) if f.kind == "sig"]
    tables = [dict(name=name, n=len(tab), ctype=ctype, rows=[", ".join(str(v) for v in tab[i:i + 8]) + ","
                                                for i in range(0, len(tab), 8)])
              for name, tab, ctype in F.tables.values()]
    return dict(body=body, stores=_stores(F, c=True), tables=tables, inputs=[(d.name, int(d.lo), int(d.hi)) for d in g.inputs],
                formats=formats, uses_div=any(" abcq_div_q(" in line or line.startswith("abcq_div_q") or
                                              "abcq_div_q(" in line for line in F.c))
