"""The traced expression type of the law language, and the builder a law module declares itself with.

A law module's `build(L, p)` runs once per profile with `L` a `Law` (this module) and `p` the
profile.  Every arithmetic on the values `L` hands out (inputs, parameters, tunables, states)
records a `Node` instead of computing a number: the step is traced into a graph, from which
codegen/law derives every other form (float64, batched numpy, ranges and Q formats, the fixed
twin and its C, the round-off bound, the equation map).  Python control flow on a traced value
is refused (`Node.__bool__`), so every branch is a `select`: the graph is the whole step.

Each node remembers the law file and line that made it (`where`) and the equation label in
force (`L.eq("25")`), so that a refusal names both.
"""
from __future__ import annotations

import itertools
import math
import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass

from ..errors import AbcDepthError

_HERE = os.path.dirname(os.path.abspath(__file__))


class LawError(AbcDepthError):
    """A law the language refuses: one line naming the law file and line, and the fix."""


class TunableBoxError(LawError):
    """A profile's [tunable] box that the law's tunable cannot take (the profile's fault: names the field)."""


def _caller() -> str:
    """file:line of the innermost frame outside the law language (the law module's statement)."""
    f = sys._getframe(1)
    while f is not None and os.path.dirname(os.path.abspath(f.f_code.co_filename)) == _HERE:
        f = f.f_back
    if f is None:  # pragma: no cover - always called from a law module
        return "?:0"
    return f"{f.f_code.co_filename}:{f.f_lineno}"


_ids = itertools.count()

#: ops with a boolean result
BOOL_OPS = frozenset({"lt", "le", "gt", "ge", "and", "or", "not", "started"})
#: ops whose value is known when the law is traced (folded into constants)
LEAF_CONST = frozenset({"const", "param"})


class Node:
    """One value of the traced step.  Build them with arithmetic and the primitives below."""

    __slots__ = ("op", "args", "val", "id", "where", "label", "name", "law", "__weakref__")

    def __init__(self, law: "Law", op: str, args: tuple = (), val=None, name: str = ""):
        self.law, self.op, self.args, self.val, self.name = law, op, args, val, name
        self.id = next(_ids)
        self.where = _caller()
        self.label = law.label if law is not None else ""
        if law is not None:
            law.nodes.append(self)

    # ---- arithmetic ---------------------------------------------------------------------------
    def _bin(self, op: str, other, swap: bool = False) -> "Node":
        o = self.law.wrap(other)
        a, b = (o, self) if swap else (self, o)
        return Node(self.law, op, (a, b))

    def __add__(self, o): return self._bin("add", o)
    def __radd__(self, o): return self._bin("add", o, True)
    def __sub__(self, o): return self._bin("sub", o)
    def __rsub__(self, o): return self._bin("sub", o, True)
    def __mul__(self, o): return self._bin("mul", o)
    def __rmul__(self, o): return self._bin("mul", o, True)
    def __truediv__(self, o): return self._bin("div", o)
    def __rtruediv__(self, o): return self._bin("div", o, True)
    def __neg__(self): return Node(self.law, "neg", (self,))
    def __pos__(self): return self
    def __abs__(self): return Node(self.law, "abs", (self,))
    def __lt__(self, o): return self._bin("lt", o)
    def __le__(self, o): return self._bin("le", o)
    def __gt__(self, o): return self._bin("gt", o)
    def __ge__(self, o): return self._bin("ge", o)
    def __and__(self, o): return self._bin("and", o)
    def __or__(self, o): return self._bin("or", o)
    def __invert__(self): return Node(self.law, "not", (self,))

    def __bool__(self):
        raise LawError(f"{_caller()}: a Python if/and/or/not/comparison chain on a traced value; "
                       "write select(cond, a, b) (and &, |, ~ for conditions)")

    def __eq__(self, o):
        raise LawError(f"{_caller()}: == on a traced value; compare with <, <=, >, >= and select()")

    __ne__ = __eq__
    __hash__ = object.__hash__

    def __float__(self):
        raise LawError(f"{_caller()}: float() of a traced value; the step must stay traced (use the primitives)")

    __int__ = __index__ = __float__

    def __pow__(self, k):
        if k == 2:
            return self * self
        raise LawError(f"{_caller()}: ** {k!r} on a traced value; only ** 2 (write x * x), or sqrt()")

    @property
    def is_bool(self) -> bool:
        return self.op in BOOL_OPS

    def __repr__(self) -> str:
        return f"<{self.op}{' ' + self.name if self.name else ''} #{self.id} {self.where.rsplit('/', 1)[-1]}>"


def _law_of(*xs) -> "Law":
    for x in xs:
        if isinstance(x, Node):
            return x.law
    raise LawError(f"{_caller()}: a primitive needs at least one traced value")


# ---- primitives ---------------------------------------------------------------------------------
def select(cond, a, b) -> Node:
    """a where cond holds, else b (both are computed: the step has no Python branches)."""
    L = _law_of(cond, a, b)
    c = L.wrap(cond)
    if not c.is_bool:
        raise LawError(f"{_caller()}: select() condition must be a comparison (got {c.op})")
    return Node(L, "select", (c, L.wrap(a), L.wrap(b)))


def clip(x, lo, hi) -> Node:
    """x limited to [lo, hi] (lo, hi known when the law is traced: numbers, parameters)."""
    L = _law_of(x)
    return Node(L, "clip", (L.wrap(x), L.wrap(lo), L.wrap(hi)))


def minimum(a, b) -> Node:
    L = _law_of(a, b)
    return Node(L, "min", (L.wrap(a), L.wrap(b)))


def maximum(a, b) -> Node:
    L = _law_of(a, b)
    return Node(L, "max", (L.wrap(a), L.wrap(b)))


def sqrt(x) -> Node:
    """The square root; the analysis refuses an argument whose range reaches below 0."""
    L = _law_of(x)
    return Node(L, "sqrt", (L.wrap(x),))


def exp_neg(x) -> Node:
    """exp(-x) for x >= 0 (the analysis refuses a range reaching below 0): in fixed point a table of
    exp(-x) 1/32 apart in x, linearly interpolated (abcq_interp_u), its error in the round-off bound."""
    L = _law_of(x)
    return Node(L, "expn", (L.wrap(x),))


def project_ball(xs, radius, norm: bool = False):
    """Gradient projection onto the ball ||x|| <= radius: xs where their norm m is inside, else xs
    scaled by radius / m (radius known at trace time).  Each component of the result lies in
    [-radius, radius], which the analysis takes from here (the norm bounds every component).
    With norm=True, also the norm of the result, min(m, radius) (a clip: m >= 0): (xs, norm)."""
    xs = list(xs)
    L = _law_of(*xs)
    r = L.wrap(radius)
    if r.op not in ("const", "param"):
        raise LawError(f"{_caller()}: project_ball radius must be known when the law is traced")
    n2 = xs[0] * xs[0]
    for x in xs[1:]:
        n2 = n2 + x * x
    m = sqrt(n2)
    scale = r / maximum(m, r)   # in (0, 1]: exactly 1 inside the ball
    out = [Node(L, "ball", (x * scale, r)) for x in xs]
    return (out, clip(m, 0.0, r)) if norm else out


def normalise(ws, floor: float):
    """Wang's normalised basis (the fuzzy approximator's eq. 23): (sum, [w_l / sum]) for weights
    w_l >= 0 (the analysis checks their ranges), the sum held at `floor` or above (floor > 0, known
    when the law is traced: a lower bound of the sum the law justifies, so the divisor is away from
    0; were the sum below it, the weights are divided by the floor).  Each share lies in [0, 1], and
    they sum to 1: the analysis takes both from here.  One division: the reciprocal of the sum."""
    ws = list(ws)
    L = _law_of(*ws)
    if isinstance(floor, Node) or not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor > 0):
        raise LawError(f"{_caller()}: normalise floor must be a number > 0 known when the law is traced "
                       f"(a lower bound of the sum of the weights), got {floor!r}")
    ws = [L.wrap(w) for w in ws]
    total = ws[0]
    for w in ws[1:]:
        total = total + w
    rec = 1.0 / maximum(total, float(floor))
    return total, [Node(L, "share", (w * rec, *ws)) for w in ws]


def round_int(x) -> Node:
    """x rounded to a whole number (half up): an integer signal, e.g. a PWM pulse in µs."""
    L = _law_of(x)
    return Node(L, "round", (L.wrap(x),))


def deadzone(u, u_l, u_r) -> Node:
    """Dead-zone translation (the paper's eq. 31): u + u_r for u >= 0, u + u_l below."""
    L = _law_of(u)
    u = L.wrap(u)
    return u + select(u >= 0, u_r, u_l)


# ---- declarations -------------------------------------------------------------------------------
@dataclass
class Decl:
    """A declared input, parameter, tunable, state or signal of the law."""

    kind: str           # input | param | tunable | state | signal
    name: str
    node: Node
    unit: str = ""
    doc: str = ""
    where: str = ""
    label: str = ""
    lo: float | None = None      # inputs, states: the declared range/bound
    hi: float | None = None
    init: float = 0.0            # states: the value after init
    key: str = ""                # params, tunables: the profile key
    param_id: str = ""           # tunables: the parameter id (MAVLink param id)
    value: float = 0.0           # params, tunables: the profile's value
    box: tuple | None = None     # tunables: [lo, hi] from the profile's [tunable]
    integer: bool = False        # inputs and signals that are whole numbers (µm, µs)
    next: Node | None = None     # states: the value after the step
    positive: bool = False       # tunables: must stay > 0 (else >= 0)


@dataclass
class Filter:
    """A linear filter block: states updated by a linear recurrence driven by input nodes (the law's
    inputs, or states outside the block with a bound)."""

    name: str
    states: tuple
    inputs: tuple
    where: str


@dataclass
class Telem:
    name: str
    node: Node
    scale: float


class Law:
    """The builder a law module's `build(L, p)` declares its law with (docs/laws.md)."""

    def __init__(self, profile, module: str, path: str):
        self.p, self.module, self.path = profile, module, path
        self.nodes: list[Node] = []
        self.decls: dict[str, Decl] = {}
        self.order: list[str] = []
        self.filters: list[Filter] = []
        self.telemetry: list[Telem] = []
        self.reports: list[Telem] = []
        self.equations: dict[str, str] = {}
        self.label = ""
        self.reads: set = set()     # the (section, key) pairs of the profile the law read
        self.started = Node(self, "started", name="started")

    # ---- values -------------------------------------------------------------------------------
    def wrap(self, x) -> Node:
        if isinstance(x, Node):
            if x.law is not self:
                raise LawError(f"{_caller()}: a value of another law's trace")
            return x
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise LawError(f"{_caller()}: {x!r} is not a finite number or a traced value")
        return Node(self, "const", val=float(x))

    def _declare(self, d: Decl) -> Node:
        if not d.name.isidentifier() or d.name.startswith("_"):
            raise LawError(f"{d.where}: name {d.name!r} must be a C identifier not starting with _")
        if d.name in self.decls:
            raise LawError(f"{d.where}: {d.name!r} declared twice (first at {self.decls[d.name].where})")
        self.decls[d.name] = d
        self.order.append(d.name)
        return d.node

    def input(self, name: str, lo: float, hi: float, unit: str, doc: str = "") -> Node:
        """A measured input of the step, a whole number in `unit` inside [lo, hi] (clamped there)."""
        w = _caller()
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise LawError(f"{w}: input {name} range [{lo}, {hi}] must be finite with lo < hi")
        n = Node(self, "input", name=name)
        return self._declare(Decl("input", name, n, unit, doc, w, self.label, lo, hi, integer=True))

    def _profile_value(self, key: str, w: str, default: float | None = None) -> float:
        sec, _, k = key.partition(".")
        raw = self.p.raw
        if not k or sec not in raw or not isinstance(raw[sec], dict) or k not in raw[sec]:
            if default is not None and k:
                return float(default)
            raise LawError(f"{w}: profile key [{sec}] {k or '?'} not found in profile {self.p.name!r}; "
                           f"add it to the profile (or bind the parameter to an existing key)")
        v = raw[sec][k]
        self.reads.add((sec, k))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise LawError(f"{w}: profile key [{sec}] {k} = {v!r} must be a finite number")
        return float(v)

    def param(self, name: str, key: str, unit: str = "", doc: str = "", value: float | None = None,
              default: float | None = None) -> Node:
        """A parameter bound to the profile key `key` ("section.key"), fixed when the law is traced.
        `value` overrides the profile's (a value the profile derives); `default` is taken when the
        profile has no such key."""
        w = _caller()
        v = self._profile_value(key, w, default) if value is None else float(value)
        n = Node(self, "param", val=v, name=name)
        return self._declare(Decl("param", name, n, unit, doc, w, self.label, key=key, value=v))

    def tunable(self, name: str, key: str, param_id: str, unit: str = "", doc: str = "",
                positive: bool = False, box: tuple | None = None, default: float | None = None) -> Node:
        """A gain bound to profile key `key` that may change in flight (a PARAM_SET `param_id`) inside a
        box: the profile's [tunable] `name` = [lo, hi], else `box` here.  A tunable with neither is
        refused (the analysis must cover every value it may take)."""
        w = _caller()
        if not (0 < len(param_id) <= 16 and param_id.replace("_", "").isalnum()):
            raise LawError(f"{w}: tunable {name}: parameter id {param_id!r} must be 1-16 letters, digits, _")
        v = self._profile_value(key, w, default)
        law_box = box(v) if callable(box) else box   # a box relative to the value: box=lambda v: (v / 2, 2 * v)
        box = next(((t.lo, t.hi) for t in self.p.tunable if t.key == name), None)
        raw_box = (self.p.raw.get("tunable") or {}).get(name)
        where = f"[tunable] {name}"
        if box is None and raw_box is None:
            if law_box is None:
                raise LawError(f"{w}: tunable {name} has no box: give box=(lo, hi) here, or [tunable] {name} = "
                               "[lo, hi] in the profile (or make it L.param)")
            if not (len(law_box) == 2 and all(math.isfinite(float(x)) for x in law_box) and law_box[0] <= law_box[1]):
                raise LawError(f"{w}: tunable {name}: box {law_box!r} must be two finite numbers lo <= hi")
            box = (float(law_box[0]), float(law_box[1]))
            where = f"tunable {name} (box at {w})"
        if box is None and raw_box is not None:
            if not (isinstance(raw_box, list) and len(raw_box) == 2 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in raw_box)):
                raise TunableBoxError(f"{where} must be a list of two finite numbers [lo, hi] (got {raw_box!r})")
            box = (float(raw_box[0]), float(raw_box[1]))
            if box[0] > box[1]:
                raise TunableBoxError(f"{where} = {raw_box!r} has lo > hi; write it as [{box[1]:g}, {box[0]:g}]")
        if box is not None:
            lo, hi = box
            if positive and not lo > 0:
                raise TunableBoxError(f"{where} low end must be > 0 (got {lo:g}): the law needs {name} positive; "
                                      "raise it")
            if not positive and lo < 0:
                raise TunableBoxError(f"{where} low end must be >= 0 (got {lo:g}); raise it")
            if not lo <= v <= hi:
                sec, _, k = key.partition(".")
                raise TunableBoxError(f"{where} = [{lo:g}, {hi:g}] does not hold the profile's value [{sec}] {k} = "
                                      f"{v:g}; widen the range or change the value")
            if max(abs(lo), abs(hi)) > 3.0e38:
                raise TunableBoxError(f"{where} end beyond float32; narrow it")
        n = Node(self, "tun", val=v, name=name)
        return self._declare(Decl("tunable", name, n, unit, doc, w, self.label, key=key, param_id=param_id,
                                  value=v, box=box, positive=positive))

    def state(self, name: str, init: float = 0.0, bound: tuple | None = None, unit: str = "",
              doc: str = "") -> Node:
        """A state of the law: its value at the start of the step.  `bound`: the range the law
        guarantees (a clip or projection of its next value); None: the analysis derives it (a filter
        block, or a fixed point of the interval iteration).  Set its next value with `L.next`."""
        w = _caller()
        lo, hi = (None, None) if bound is None else (float(bound[0]), float(bound[1]))
        if bound is not None and not (math.isfinite(lo) and math.isfinite(hi) and lo <= init <= hi):
            raise LawError(f"{w}: state {name}: bound {bound} must be finite and hold the initial value {init}")
        n = Node(self, "state", name=name)
        return self._declare(Decl("state", name, n, unit, doc, w, self.label, lo, hi, init=float(init)))

    def next(self, state: Node, value) -> None:
        """The state's value after the step."""
        w = _caller()
        d = self.decls.get(state.name) if isinstance(state, Node) and state.op == "state" else None
        if d is None:
            raise LawError(f"{w}: L.next() takes a state of this law (from L.state)")
        if d.next is not None:
            raise LawError(f"{w}: state {d.name}: next value set twice")
        d.next = self.let(d.name + "_next", value, d.unit, f"{d.name} after the step", _store=False)

    def let(self, name: str, value, unit: str = "", doc: str = "", _store: bool = True) -> Node:
        """A named signal of the step, kept in the state struct (telemetry, lockstep checks)."""
        w = _caller()
        n = self.wrap(value)
        if n.name or n.op == "const":
            n = Node(self, "copy", (n,))
        n.name = name
        d = Decl("signal" if _store else "next", name, n, unit, doc, w, self.label, integer=n.op == "round")
        if not _store:
            return n
        return self._declare(d)

    def filter(self, name: str, states, inputs) -> None:
        """Declare a linear filter block: `states` follow a linear recurrence driven by `inputs` (one node
        or a tuple: the law's inputs, or bounded states outside the block), bounded by the l1 norms of
        its impulse responses (its start values a state that inputs in range reach)."""
        w = _caller()
        sts = tuple(states)
        ins = tuple(inputs) if isinstance(inputs, (tuple, list)) else (inputs,)
        if not sts or any(not isinstance(s, Node) or s.op != "state" for s in sts):
            raise LawError(f"{w}: filter {name}: states must be states of this law")
        if not ins or any(not isinstance(i, Node) or i.op not in ("input", "state") or any(i is s for s in sts)
                          for i in ins):
            raise LawError(f"{w}: filter {name}: its inputs must be the law's inputs or states outside the block")
        self.filters.append(Filter(name, sts, ins, w))

    def telemetry_value(self, name: str, signal: Node, scale: float = 1.0) -> None:
        """A value of the law's telemetry array: a stored signal or state times `scale` (to SI units)."""
        self.telemetry.append(Telem(name, self._stored(f"telemetry {name}", signal, _caller()), float(scale)))

    def _stored(self, what: str, node: Node, w: str) -> Node:
        """The stored node for `node`: a signal (L.let), a state, or a state's next value (its state)."""
        if isinstance(node, Node):
            if node.name in self.decls and self.decls[node.name].kind in ("signal", "state"):
                return node
            for d in self.kind("state"):
                if d.next is node or (d.next is not None and d.next.op == "copy" and d.next.args[0] is node):
                    return d.node
        raise LawError(f"{w}: {what}: give a signal from L.let, a state, or a state's next value")

    def report(self, name: str, signal: Node, scale: float = 1.0) -> None:
        """A value the simulations report and plot (host.sim's StepOut: "e", "e1", "u_c0", "norm", "z",
        "r", ...): a stored signal or state (its value after the step) times `scale`."""
        self.reports.append(Telem(name, self._stored(f"report {name}", signal, _caller()), float(scale)))

    @contextmanager
    def eq(self, label: str, text: str = ""):
        """Label the statements inside with the paper's (or the law's) equation number."""
        old = self.label
        self.label = str(label)
        if text:
            self.equations.setdefault(self.label, text)
        try:
            yield
        finally:
            self.label = old

    # ---- views for the passes --------------------------------------------------------------
    def kind(self, k: str) -> list[Decl]:
        return [self.decls[n] for n in self.order if self.decls[n].kind == k]
