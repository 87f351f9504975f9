"""Adapters: a law's fixed-point or float32 controller (Python twin or C build) behind the float interface.

``step(state, z_meas_m, z_d_m) -> (state, StepOut)``, as `host.controllers.Controller` asks.
The depth and set-point are rounded to whole µm (what the firmware hands the controller),
and the command given to the plant is the integer PWM minus neutral, which is what the ESC
receives.
"""
from __future__ import annotations


from codegen.reference import StepOut


class _Adapter:
    """The common part: integer µm in, the twin's (or the C build's) state out, then `_out`."""

    state_type: type = object

    def __init__(self, impl, name: str):
        self.impl, self.name = impl, name
        self.d = impl.d
        self._st, self._swap = None, None

    def init(self):
        self._st, self._swap = self.impl.init(), None
        return self._st

    # ---- tunable gains (docs/model.md, "Tunable gains"): the C API's behaviour -----------------
    @property
    def tunables(self) -> tuple:
        """The profile's [tunable] gains (codegen.profile.Tunable: key, param, lo, hi, default)."""
        return self.impl.tunables

    def tunable_set(self, idx: int, value: float) -> bool:
        """abc_tunable_set on the state in force: True and the value applies from the next step on
        (finite, inside the box); False and nothing changes otherwise."""
        cur = self._swap[1] if self._swap is not None else self._st
        ok, new = self.impl.tunable_set(cur, idx, value)
        if ok:
            self._swap = (self._st, new)   # the next step() of the state handed out uses `new`
        return ok

    def tunable_get(self, idx: int) -> float:
        """abc_tunable_get: the value in force for the next step."""
        return self.impl.tunable_get(self._swap[1] if self._swap is not None else self._st, idx)

    def step(self, st, z_meas: float, z_d: float):
        if self._swap is not None and st is self._swap[0]:
            st = self._swap[1]
        self._swap = None
        st = self.impl.step(st, int(round(z_meas * 1e6)), int(round(z_d * 1e6)))
        self._st = st
        s = st if isinstance(st, self.state_type) else self.impl.to_fstate(st)
        return st, self._out(s, self._neutral())

    def _neutral(self) -> int:
        raise NotImplementedError

    def _out(self, s, neutral: int) -> StepOut:
        raise NotImplementedError


class LawAdapter(_Adapter):
    """A law module's fixed-point twin or C build (codegen/law), reported through the law's own
    L.report values (host.sim's StepOut fields), each a stored field times its scale."""

    def __init__(self, impl, name: str):
        super().__init__(impl, name)
        F = self.d
        g = F.g
        self.state_type = getattr(impl, "State", None) or impl._state_type
        fixed = hasattr(F, "frac")   # a Q-format design; a float32 one holds the values as they are
        self._rep = [(t.name, t.node.name,
                      (2.0 ** -F.frac[g.law.decls[t.node.name].node.id] if fixed else 1.0) * t.scale)
                     for t in g.law.reports]
        self._pwm0 = int(round(g.p.neutral_us))

    def _neutral(self) -> int:
        return self._pwm0

    def _out(self, s, neutral):
        rep = {k: getattr(s, f) * m for k, f, m in self._rep}
        return StepOut(rep.get("e", 0.0), rep.get("e1", 0.0), rep.get("e2", 0.0), rep.get("s", 0.0),
                       rep.get("s_eps", 0.0), rep.get("u_c0", 0.0), float(s.pwm - neutral), float(s.pwm),
                       abs(rep.get("norm", 0.0)), rep.get("dm", 0.0), rep.get("z", 0.0), rep.get("r", 0.0))
