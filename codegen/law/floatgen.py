"""The float64 forms of a traced law: the scalar reference step and the batched numpy step.

Both are Python source generated from the graph (one statement per node, in order) and compiled
once, so that the reference runs at the speed of hand-written code and the batched form at numpy's.
State and inputs are dicts: ``S`` (the states by name and ``started``), ``I`` (the inputs), ``T``
(the tunables in force); the step returns the new state and the step's signals.
"""
from __future__ import annotations

import math

import numpy as np

from .trace import Graph

_SCALAR = {
    "sel": "({1} if {0} else {2})", "clip": "_clip({0}, {1}, {2})", "min": "min({0}, {1})", "expn": "math.exp(-{0})",
    "max": "max({0}, {1})", "sqrt": "math.sqrt({0})", "round": "math.floor({0} + 0.5)", "abs": "abs({0})",
    "and": "({0} and {1})", "or": "({0} or {1})", "not": "(not {0})",
}
_BATCH = {
    "sel": "np.where({0}, {1}, {2})", "clip": "np.clip({0}, {1}, {2})", "min": "np.minimum({0}, {1})",
    "expn": "np.exp(-{0})",
    "max": "np.maximum({0}, {1})", "sqrt": "np.sqrt({0})", "round": "np.floor({0} + 0.5)", "abs": "np.abs({0})",
    "and": "np.logical_and({0}, {1})", "or": "np.logical_or({0}, {1})", "not": "np.logical_not({0})",
}
_INFIX = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<=", "gt": ">", "ge": ">="}


def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def python_source(g: Graph, batch: bool = False, forced: dict | None = None, all_values: bool = False,
                  clamp: bool = True) -> str:
    """The step as Python source.  `forced`: {select node id: name of a variable} whose value picks the
    branch instead of the condition (the round-off check evaluates the float step on the fixed
    step's branches)."""
    fn = _BATCH if batch else _SCALAR
    out = ["def step(S, I, T, F=None):"]
    ref = {}
    for n in g.nodes:
        v = f"v{n.id}"
        if n.id in g.const:
            ref[n.id] = repr(g.const[n.id])
            continue
        a = [ref[x.id] for x in n.args]
        if n.op == "input":
            d = g.law.decls[n.name]
            e = (f"I[{n.name!r}]" if not clamp else f"np.clip(I[{n.name!r}], {d.lo!r}, {d.hi!r})" if batch
                 else f"_clip(I[{n.name!r}], {d.lo!r}, {d.hi!r})")
        elif n.op == "state":
            e = f"S[{n.name!r}]"
        elif n.op == "started":
            e = "S['started']"
        elif n.op == "tun":
            e = f"T[{n.name!r}]"
        elif n.op in ("copy", "ball", "share"):
            ref[n.id] = a[0]
            continue
        elif n.op == "neg":
            e = f"(-{a[0]})"
        elif n.op in _INFIX:
            e = f"({a[0]} {_INFIX[n.op]} {a[1]})"
        elif n.op == "select":
            c = f"F[{n.id}]" if forced is not None and n.id in forced else a[0]
            e = fn["sel"].format(c, a[1], a[2])
        else:
            e = fn[n.op].format(*a)
        out.append(f"    {v} = {e}")
        ref[n.id] = v
    if all_values:
        out.append(f"    return {{{', '.join(f'{k}: {v}' for k, v in ref.items())}}}")
        return "\n".join(out) + "\n"
    items = [f"{d.name!r}: {ref[d.node.id]}" for d in g.signals]
    nxt = [f"{d.name!r}: {ref[d.next.id]}" for d in g.states]
    out.append(f"    return {{'started': True, {', '.join(nxt)}}}, {{{', '.join(items)}}}")
    return "\n".join(out) + "\n"


def compile_step(g: Graph, batch: bool = False, forced: dict | None = None):
    ns = {"math": math, "np": np, "_clip": _clip}
    exec(compile(python_source(g, batch, forced), f"<law {g.name} float{' batch' if batch else ''}>", "exec"), ns)
    return ns["step"]


def node_values(g: Graph, S: dict, I: dict, T: dict, clamp: bool = True) -> dict:
    """Every live node's value (node id -> value; batched when the inputs are arrays)."""
    ns = {"math": math, "np": np, "_clip": _clip}
    exec(compile(python_source(g, batch=True, all_values=True, clamp=clamp), f"<law {g.name} values>", "exec"), ns)
    n = len(next(iter(I.values())))
    with np.errstate(all="ignore"):   # unit vectors through a law that the analysis may yet refuse
        vals = ns["step"](S, I, T)
    return {k: (np.full(n, v) if np.ndim(v) == 0 else v) for k, v in vals.items()}


class FloatLaw:
    """The float64 reference of a law: init() -> state, step(state, inputs) -> (state, signals)."""

    def __init__(self, g: Graph):
        self.g = g
        self._step = compile_step(g)
        self.tun = {d.name: d.value for d in g.tunables}

    def init(self) -> dict:
        return {"started": False, **{d.name: d.init for d in self.g.states}}

    def step(self, st: dict, inputs: dict) -> tuple[dict, dict]:
        return self._step(st, inputs, self.tun)


class BatchLaw:
    """The same step over N plants at once: every value an array of N."""

    def __init__(self, g: Graph, n: int):
        self.g, self.n = g, n
        self._step = compile_step(g, batch=True)
        self.tun = {d.name: np.full(n, d.value) for d in g.tunables}

    def init(self) -> dict:
        st = {"started": np.zeros(self.n, dtype=bool)}
        st.update({d.name: np.full(self.n, d.init) for d in self.g.states})
        return st

    def step(self, st: dict, inputs: dict) -> tuple[dict, dict]:
        new, sig = self._step(st, inputs, self.tun)
        new["started"] = np.ones(self.n, dtype=bool)
        return new, sig
