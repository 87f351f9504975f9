"""Controllers by name: the one factory the CLI, the experiments and the sweeps use.

Every controller satisfies `Controller`: ``init() -> state`` and
``step(state, z_meas_m, z_d_m) -> (state, StepOut)``.  The float64 references live in
`codegen.reference`; the fixed-point and float32 twins and the generated C are wrapped by
the adapters of `host.adapters`.  The whole firmware application (``firmware``,
``firmware-woc``) is not a step function: it runs through `host.firmware_sim`.
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from codegen.profile import Profile
from codegen.reference import CONTROLLERS as FLOAT_CONTROLLERS
from codegen.reference import StepOut, make_controller as make_float

#: name -> (numeric variant, implementation, dead-zone compensation)
GENERATED = {
    "c": ("fixed", "c", True), "c-woc": ("fixed", "c", False), "fixed": ("fixed", "twin", True),
    "c-f32": ("f32", "c", True), "c-f32-woc": ("f32", "c", False), "f32": ("f32", "twin", True),
}
FIRMWARE = ("firmware", "firmware-woc")
NAMES = FLOAT_CONTROLLERS + tuple(GENERATED) + FIRMWARE
#: the CLI's result label of each generated controller after the law's title ("ABC_c", "PID_c")
LABELS = {("fixed", "twin", True): "_fixed", ("fixed", "c", True): "_c", ("fixed", "c", False): "_c_woc",
          ("f32", "twin", True): "_f32", ("f32", "c", True): "_c_f32", ("f32", "c", False): "_c_f32_woc"}


@runtime_checkable
class Controller(Protocol):
    """What a closed loop needs of a controller (float, twin, C build, and later laws alike)."""

    name: str

    def init(self) -> Any:
        """A fresh state (power-on: estimates and adaptive terms at their initial values)."""

    def step(self, state: Any, z_meas: float, z_d: float) -> tuple[Any, StepOut]:
        """One control period: measured depth and set-point (m, down positive) -> (state, command)."""


def is_firmware(kind: str) -> bool:
    return kind in FIRMWARE


def make_controller(kind: str, profile: Profile) -> Controller:
    """Build the controller `kind` (one of NAMES, firmware excepted) for `profile`."""
    if kind in FLOAT_CONTROLLERS:
        return make_float(kind, profile)
    if kind not in GENERATED:
        raise ValueError(f"controller {kind!r} unknown; use one of: {', '.join(n for n in NAMES if n not in FIRMWARE)}")
    from codegen.variants import variant_for

    numeric, impl, comp = GENERATED[kind]
    p = profile.with_changes(numeric=numeric, thruster={"deadzone_compensation": comp})
    v = variant_for(p)  # the profile's law (controller = "abc" | "pid") in this numeric format
    return variant_controller(v, p, impl, v.title + LABELS[(numeric, impl, comp)])


def variant_controller(v, profile: Profile, impl: str, name: str):
    """A generated variant as a closed-loop controller: impl "twin" (Python) or "c" (the generated C,
    host build), behind the adapter of the variant's kind (host.adapters)."""
    from . import adapters
    from .cbuild import CController

    core = v.twin(profile) if impl == "twin" else CController(profile)
    return ADAPTERS[v.adapter](adapters)(core, name)


#: the adapter of each variant kind (codegen/variants.py Variant.adapter)
ADAPTERS = {"law": lambda a: a.LawAdapter}
