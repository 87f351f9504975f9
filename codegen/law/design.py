"""The law of a profile, traced once and kept: its graph, fixed design, float controller, telemetry.

`law_spec(profile)`: a bundled law's name (`controller = "pid"`) or the path of a law file
(`law = "my_law.py"` in the profile, relative to it).  Everything downstream asks here, so a law is
traced once per profile content.
"""
from __future__ import annotations

import json
import math
from functools import lru_cache

from .graph import LawError
from .trace import Graph, load_module, trace


def law_spec(profile) -> str:
    path = getattr(profile, "law_path", "") or ""
    return path or profile.controller


def _key(profile, spec: str) -> str:
    return json.dumps([spec, profile.raw, profile.name], sort_keys=True, default=str)


_GRAPHS: dict = {}
_FIXED: dict = {}
_F32: dict = {}


def _cached(store: dict, profile, spec: str | None, build):
    """build(profile, spec), kept per profile content and law (at most 64 of each kind)."""
    spec = spec or law_spec(profile)
    k = _key(profile, spec)
    v = store.get(k)
    if v is None:
        if len(store) > 64:
            store.clear()
        v = store[k] = build(profile, spec)
    return v


def graph(profile, spec: str | None = None) -> Graph:
    return _cached(_GRAPHS, profile, spec, lambda p, s: trace(s, p))


def fixed_design(profile, spec: str | None = None):
    from .fixed import design

    return _cached(_FIXED, profile, spec, lambda p, s: design(graph(p, s)))


def f32_design(profile, spec: str | None = None):
    from .f32 import design_f32

    return _cached(_F32, profile, spec, lambda p, s: design_f32(graph(p, s)))


@lru_cache(maxsize=None)
def telemetry_layout(spec: str, base: tuple, app_fields: tuple) -> tuple:
    """(array name, array id, the whole array's value names): the application's values at their places
    in `base` (ABCSTATE), the law's own in the places between, any further ones after."""
    mod = load_module(spec)
    name, aid, own = mod.TELEMETRY
    own = list(own)
    out = []
    for f in base:
        if f in app_fields:
            out.append(f)
        else:
            out.append(own.pop(0) if own else f"spare_{len(out)}")
    return name, int(aid), tuple(out + own)


class FloatController:
    """The float64 reference of a law behind the controllers' interface: init(), step(state, z_meas,
    z_d) -> (state, StepOut) in metres, and the tunables as the generated C offers them (kept in float64)."""

    def __init__(self, profile, spec: str | None = None, name: str | None = None):
        from .floatgen import FloatLaw

        self.p = profile
        self.g = graph(profile, spec)
        self.law = FloatLaw(self.g)
        self.name = name or self.g.title
        self._reports = [(t.name, t.node.name, t.scale) for t in self.g.law.reports]
        self._states = {d.name for d in self.g.states}
        self._tun0 = dict(self.law.tun)

    def init(self):
        self.law.tun = dict(self._tun0)
        return self.law.init()

    def step(self, st, z_meas: float, z_d: float):
        from ..reference import StepOut

        new, sig = self.law.step(st, {"zm": z_meas * 1e6, "zd": z_d * 1e6})
        rep = {k: (new[f] if f in self._states else sig[f]) * s for k, f, s in self._reports}
        u = sig["u"]
        return new, StepOut(rep.get("e", 0.0), rep.get("e1", 0.0), rep.get("e2", 0.0), rep.get("s", 0.0),
                            rep.get("s_eps", 0.0), rep.get("u_c0", 0.0), u, self.p.neutral_us + u,
                            abs(rep.get("norm", 0.0)), rep.get("dm", 0.0), rep.get("z", 0.0), rep.get("r", 0.0))

    @property
    def tunables(self) -> tuple:
        from ..profile import Tunable

        return tuple(Tunable(d.name, d.param_id, d.box[0], d.box[1], d.value) for d in self.g.tunables)

    def tunable_set(self, idx: int, value: float) -> bool:
        ts = self.tunables
        if not 0 <= idx < len(ts):
            return False
        v = float(value)
        if not (math.isfinite(v) and ts[idx].lo <= v <= ts[idx].hi):
            return False
        self.law.tun[ts[idx].key] = v
        return True

    def tunable_get(self, idx: int) -> float:
        ts = self.tunables
        return self.law.tun[ts[idx].key] if 0 <= idx < len(ts) else float("nan")


__all__ = ["FloatController", "LawError", "f32_design", "fixed_design", "graph", "law_spec", "telemetry_layout"]
