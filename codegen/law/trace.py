"""Find a law module (bundled by name, or a file of the user's), trace it for a profile, and prepare
the graph the passes work on: live nodes in order, constants folded, structural checks."""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import math
import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from .graph import LEAF_CONST, Decl, Law, LawError, Node

#: what a law module must define
REQUIRED = ("NAME", "TITLE", "TELEMETRY", "build")
#: signals the firmware reads of every law (the application, the host port): declared by L.let
FIRMWARE_SIGNALS = {"u": "the command increment after saturation, µs", "pwm": "the PWM pulse, µs"}


def _first_frame_in(tb, path: str) -> str:
    frames = [f for f in traceback.extract_tb(tb) if Path(f.filename).resolve() == Path(path).resolve()]
    f = frames[-1] if frames else traceback.extract_tb(tb)[-1]
    return f"{f.filename}:{f.lineno}"


def load_module(spec: str):
    """The law module: a bundled law by name ("pid") or a path to a .py file."""
    if spec.endswith(".py") or "/" in spec or "\\" in spec:
        path = Path(spec)
        if not path.is_file():
            raise LawError(f"{spec}: law file not found; give the path of a .py law module")
        digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        name = f"abcdepth_userlaw_{path.stem}_{digest}"
        mspec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(mspec)
        try:
            mspec.loader.exec_module(mod)
        except LawError:
            raise
        except SyntaxError as e:
            raise LawError(f"{e.filename}:{e.lineno}: the law file does not parse ({e.msg}); fix the syntax") from None
        except Exception as e:  # the user's module: any failure is one line naming where
            raise LawError(f"{_first_frame_in(e.__traceback__, str(path))}: the law file failed to import "
                           f"({type(e).__name__}: {e}); fix it") from None
        sys.modules.setdefault(name, mod)
    else:
        from ..laws import BUNDLED

        if spec not in BUNDLED:
            raise LawError(f"law {spec!r} unknown; use one of {', '.join(BUNDLED)} or the path of a law file")
        mod = importlib.import_module(f"codegen.laws.{BUNDLED[spec]}")
    missing = [k for k in REQUIRED if not hasattr(mod, k)]
    if missing:
        raise LawError(f"{mod.__file__}:1: a law module must define {', '.join(missing)} (docs/laws.md)")
    return mod


@dataclass
class Graph:
    """A traced law, prepared: the builder's declarations and the live nodes in evaluation order."""

    law: Law
    module: object
    name: str
    title: str
    path: str
    nodes: list = field(default_factory=list)       # live, in order (arguments first)
    const: dict = field(default_factory=dict)       # node id -> folded value (const/param cones)
    uses: dict = field(default_factory=dict)        # node id -> number of uses

    @property
    def p(self):
        return self.law.p

    def decls(self, kind: str) -> list[Decl]:
        return self.law.kind(kind)

    @property
    def states(self) -> list[Decl]:
        return self.decls("state")

    @property
    def inputs(self) -> list[Decl]:
        return self.decls("input")

    @property
    def tunables(self) -> list[Decl]:
        return self.decls("tunable")

    @property
    def signals(self) -> list[Decl]:
        return self.decls("signal")

    def is_const(self, n: Node) -> bool:
        return n.id in self.const

    @property
    def telemetry_array(self) -> tuple:
        return tuple(self.module.TELEMETRY)


_FOLD = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
    "div": lambda a, b: a / b, "neg": lambda a: -a, "abs": abs, "min": min, "max": max,
    "copy": lambda a: a, "sqrt": math.sqrt, "expn": lambda a: math.exp(-a),
}


def trace(spec, profile) -> Graph:
    """Trace the law `spec` (a name, a path, or a module) for `profile` and prepare its graph."""
    mod = load_module(spec) if isinstance(spec, str) else spec
    path = str(Path(mod.__file__))
    L = Law(profile, mod.__name__, path)
    try:
        mod.build(L, profile)
    except LawError:
        raise
    except Exception as e:
        raise LawError(f"{_first_frame_in(e.__traceback__, path)}: the law's build() failed "
                       f"({type(e).__name__}: {e}); fix the law") from None
    g = Graph(L, mod, str(mod.NAME), str(mod.TITLE), path)
    _check(g)
    _prepare(g)
    return g


def _check(g: Graph) -> None:
    L = g.law
    for d in g.states:
        if d.next is None:
            raise LawError(f"{d.where}: state {d.name} has no next value; set it with L.next({d.name}, ...)")
    names = {d.name for d in g.signals}
    for s, what in FIRMWARE_SIGNALS.items():
        if s not in names:
            raise LawError(f"{g.path}:1: the law must declare L.let({s!r}, ...): {what}")
    arr = tuple(g.module.TELEMETRY)
    if len(arr) != 3 or not isinstance(arr[0], str) or not isinstance(arr[1], int) or len(arr[0]) > 9:
        raise LawError(f"{g.path}:1: TELEMETRY must be (array name of <= 9 characters, array id, value names)")
    declared = tuple(arr[2])
    given = tuple(t.name for t in L.telemetry)
    if given != declared:
        raise LawError(f"{g.path}:1: telemetry values {given} do not match TELEMETRY's {declared}; "
                       "give each with L.telemetry_value in that order")
    if not g.inputs:
        raise LawError(f"{g.path}:1: the law declares no input (L.input)")


def _prepare(g: Graph) -> None:
    L = g.law
    roots = [d.node for d in g.signals] + [d.next for d in g.states] + [t.node for t in L.telemetry]
    live: set[int] = set()
    stack = list(roots)
    while stack:
        n = stack.pop()
        if n.id in live:
            continue
        live.add(n.id)
        stack.extend(n.args)
    for f in L.filters:
        live |= {i.id for i in f.inputs}
    g.nodes = [n for n in L.nodes if n.id in live]
    for n in g.nodes:
        for a in n.args:
            g.uses[a.id] = g.uses.get(a.id, 0) + 1
        if n.op in LEAF_CONST:
            g.const[n.id] = n.val
        elif n.args and n.op in _FOLD and all(a.id in g.const for a in n.args):
            try:
                g.const[n.id] = float(_FOLD[n.op](*(g.const[a.id] for a in n.args)))
            except (ZeroDivisionError, ValueError):
                raise LawError(f"{n.where}: constant {n.op} of {[g.const[a.id] for a in n.args]} is undefined "
                               "(a division by 0 or sqrt of a negative); fix the parameters") from None
            if not math.isfinite(g.const[n.id]):
                raise LawError(f"{n.where}: a constant of the law is not finite; fix the parameters")
    for n in g.nodes:
        if n.op == "clip":
            for b in n.args[1:]:
                if b.id not in g.const:
                    raise LawError(f"{n.where}: clip() bounds must be known when the law is traced "
                                   "(numbers or parameters, not tunables or signals)")
            if g.const[n.args[1].id] > g.const[n.args[2].id]:
                raise LawError(f"{n.where}: clip() with lo > hi ({g.const[n.args[1].id]:g} > "
                               f"{g.const[n.args[2].id]:g}); swap them or fix the parameters")
        if n.op == "select" and not n.args[0].is_bool:
            raise LawError(f"{n.where}: select() condition must be a comparison")
        if n.op in ("and", "or", "not") and not all(a.is_bool for a in n.args):
            raise LawError(f"{n.where}: &, |, ~ combine conditions (comparisons) only")
        if n.op in ("add", "sub", "mul", "div", "lt", "le", "gt", "ge", "min", "max") and any(a.is_bool for a in n.args):
            raise LawError(f"{n.where}: arithmetic on a condition; use select(cond, 1.0, 0.0)")
