"""The generated-controller variants: a law module (codegen/laws, or the user's law file) in one of
two numeric formats, ``fixed`` (Q formats: `LawFixed`) or ``f32`` (float32: `LawF32`).

`variant_for(profile)` picks the object from the profile's ``numeric`` and its law.  Each object
knows its design (codegen/law: ranges and formats, or the float32 statements), its Python twin,
the templates it renders (`templates_to_render`) and their context (`context`, the view model:
templates hold little logic), the state struct's fields (from the law's trace), its host compile
flags, how lockstep compares two states, and the host adapter kind that puts it behind the float
controllers' interface (host/controllers.py wraps it: codegen imports nothing of host).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from . import contract
from .profile import Profile, ProfileError


@dataclass(frozen=True)
class Field:
    """One field of the generated state struct."""

    name: str
    ctype: str
    dims: str
    doc: str
    length: int  # 0 for a scalar


def tunable_context(profile: Profile, slots: tuple[str, ...], tunables: tuple | None = None) -> dict:
    """The [tunable] table of every variant's templates (abc_tunables[], slots, the box's float32 bits);
    `tunables`: the law's (a law module's declarations), else the profile's."""
    from .fixedpoint import f32_bits_of
    from .law.f32 import c_float

    tun = profile.tunable if tunables is None else tunables
    ts = [dict(key=t.key, param=t.param, lo=f"{t.lo:g}", hi=f"{t.hi:g}", lo_lit=c_float(t.lo), hi_lit=c_float(t.hi),
               dflt_lit=c_float(t.default)) for t in tun]
    return dict(tunables=ts,
                tunable_slots=", ".join(f"{slots.index(t.key)}u" for t in tun),
                tunable_lo_bits=", ".join(f"0x{f32_bits_of(t.lo):08X}u" for t in tun),
                tunable_hi_bits=", ".join(f"0x{f32_bits_of(t.hi):08X}u" for t in tun))


def _load(path: str):
    mod, _, name = path.partition(":")
    return getattr(importlib.import_module(mod), name)


@dataclass(frozen=True)
class Variant:
    """The common part: twin, adapter, flags, comparison; subclasses add design and rendering."""

    numeric: str
    law: str
    twin_path: str          # "module:Class" of the Python twin (init/step on integer inputs)
    adapter: str            # the host adapter kind that puts twin or C build behind the float interface
                            # (host/controllers.py ADAPTERS: "fixed", "f32", "law")
    cflags: tuple[str, ...]  # host compile flags beyond the common ones
    unit: str               # what one step of difference is called in lockstep reports
    twin_label: str         # the twin's name in mismatch reports
    on_arm: bool = False    # the processor-in-the-loop (verify --target arm) runs this variant
    sig_ctype: str = "int32_t"  # the C type of a signal in the state struct
    title: str = "ABC"      # the law in result labels ("ABC_c", "PID_c")

    # --- the pipeline -----------------------------------------------------------------------
    def design(self, profile: Profile):
        raise NotImplementedError

    def templates_to_render(self) -> dict[str, str]:
        """{output file: template} for this variant."""
        raise NotImplementedError

    def context(self, profile: Profile, design) -> dict:
        """The view model of this variant's templates (the firmware settings are added by generate)."""
        raise NotImplementedError

    def extra_files(self, profile: Profile) -> dict[str, str]:
        """Files copied, not rendered ({name: text}, before the preamble)."""
        return {}

    def state_fields(self, profile: Profile, design) -> list[Field]:
        """The C struct's fields, with their C types and documented units."""
        raise NotImplementedError

    # --- closed loops and lockstep ----------------------------------------------------------
    def twin(self, profile: Profile, design=None):
        """The Python twin of the generated C for `profile` (shares `design` when given)."""
        cls = _load(self.twin_path)
        return cls(profile, fd=design) if design is not None else cls(profile)

    def diff(self, a, b) -> int:
        """Distance of two values of one state field (LSB, or float32 ulp), tuples field-wise."""
        if isinstance(a, tuple):
            return max((self.diff(x, y) for x, y in zip(a, b)), default=0)
        return abs(int(a) - int(b))

    def plain(self, x):
        """A state value as plain JSON numbers."""
        return [self.plain(y) for y in x] if isinstance(x, tuple) else int(x)


#: StepOut values the host port reads by name (hal_host.c: HOST_CTL_S, HOST_CTL_S_EPS, HOST_CTL_DM), 0 for a
#: law that does not report them
HOST_REPORTED = ("s", "s_eps", "dm")


class LawFixed(Variant):
    """A law module (codegen/laws, or a user's law file) in fixed point: design, twin, struct and C all
    derived from one trace of the law (codegen/law, docs/laws.md).  `law` is the law's name or path."""

    def design(self, profile: Profile):
        from .law.design import fixed_design

        return fixed_design(profile, self.law)

    def templates_to_render(self) -> dict[str, str]:
        return {"abc_config.h": "law_config.h.j2", "abc_controller.h": "abc_controller.h.j2",
                "abc_controller.c": "law_controller.c.j2", "abc_app_config.h": "abc_app_config.h.j2",
                "abc_law.h": "law_law.h.j2"}

    def state_fields(self, profile: Profile, design) -> list[Field]:
        from .law.emit import struct_fields

        out = []
        for f in struct_fields(design):
            if f.kind == "gains":
                out.append(Field(f.name, "int32_t", f"[{max(design.n_gains, 1)}]", f.doc, max(design.n_gains, 1)))
            else:
                unit = f" Q.{f.frac} {f.unit}" if f.kind == "sig" else (f" {f.unit}" if f.unit else "")
                out.append(Field(f.name, f.ctype(), "", f.doc + ("," + unit if unit else ""), 0))
        return out

    def _common_context(self, profile: Profile, D, ctx: dict) -> dict:
        """What the fixed and the float32 templates of a law both take: the profile's numbers, the law's
        input ranges and tunables, its telemetry array."""
        from .generate import rate_literal
        from .law.emit import tunables_of

        g = D.g
        tun = tunables_of(D)
        zd = g.law.decls[ctx["inputs"][1][0]]
        # the host port's accessors: the reported values it asks for by their StepOut names, and every state
        rep = {t.name: t.node.name for t in g.law.reports}
        host = dict(reported={k: rep.get(k) for k in HOST_REPORTED}, states=[d.name for d in g.states])
        return dict(profile=profile, rate_hz=rate_literal(profile), title=g.title, law_file=_law_file(g.path),
                    neutral=int(round(profile.neutral_us)), z_lo=int(zd.lo), z_hi=int(zd.hi),
                    gain_slots=[dict(key=t.key, value=f"{t.default:g}", lo=f"{t.lo:g}", hi=f"{t.hi:g}") for t in tun],
                    state_fields=self.state_fields(profile, D), array=contract.telemetry_for(self.law), host=host,
                    **tunable_context(profile, D.slots, tun), **ctx)

    def context(self, profile: Profile, F) -> dict:
        from .fixedpoint import f32_bits_of
        from .law.emit import c_context, tunables_of

        g = F.g
        rules = [dict(name=G.name, slot=F.slots.index(G.source), power=G.power, fc=G.fc, frac=G.frac, cq=G.cq,
                      doc=G.doc, q_default=G.q_default, q_max=G.q_max) for G in F.gains.values()]
        telem = [dict(name=t.name, field=t.node.name, frac=F.frac[g.law.decls[t.node.name].node.id], scale=t.scale,
                      scale_lit=f"{t.scale!r}f") for t in g.law.telemetry]
        return dict(
            gain_rules=rules, box_bits=True, telem=telem, f32=False, state_doc="Q formats: abc_config.h.",
            gain_default_bits=", ".join(f"0x{f32_bits_of(t.default):08X}u" for t in tunables_of(F)),
            init_values=[(d.name, int(round(d.init * 2 ** F.frac[d.node.id]))) for d in g.states if d.init != 0.0],
            **self._common_context(profile, F, c_context(F)))

    def extra_files(self, profile: Profile) -> dict[str, str]:
        from .resources import codegen_dir

        return {"abc_fixed.h": (codegen_dir() / "c" / "abc_fixed.h").read_text()}

    def twin(self, profile: Profile, design=None):
        from .law.emit import FixedTwin

        return FixedTwin(design if design is not None else self.design(profile))


class LawF32(LawFixed):
    """A law module in float32 for the M4F's FPU (codegen/law/f32.py): the same graph in single
    precision, twin and C bit for bit (0 ulp)."""

    def design(self, profile: Profile):
        from .law.design import f32_design

        return f32_design(profile, self.law)

    def templates_to_render(self) -> dict[str, str]:
        return {"abc_config.h": "law_config_f32.h.j2", "abc_controller.h": "abc_controller.h.j2",
                "abc_controller.c": "law_controller_f32.c.j2", "abc_app_config.h": "abc_app_config.h.j2",
                "abc_law.h": "law_law.h.j2"}

    def state_fields(self, profile: Profile, design) -> list[Field]:
        from .law.f32 import struct_fields_f32

        out = []
        for f in struct_fields_f32(design):
            if f.kind == "gains":
                n = max(design.n_gains, 1)
                out.append(Field(f.name, "float", f"[{n}]", f.doc, n))
            else:
                ctype = {"int": "int32_t", "uint": "uint32_t", "float": "float"}[f.kind]
                out.append(Field(f.name, ctype, "", f.doc + (f", {f.unit}" if f.unit else ""), 0))
        return out

    def context(self, profile: Profile, D) -> dict:
        from .law.emit import tunables_of
        from .law.f32 import c_context_f32, c_float, exp_neg_c

        g = D.g
        telem = [dict(name=t.name, field=t.node.name, frac=0, scale=t.scale, scale_lit=f"{t.scale!r}f")
                 for t in g.law.telemetry]
        return dict(
            gain_defaults=", ".join(c_float(t.default) for t in tunables_of(D)) or "0.0f", box_bits=False,
            telem=telem, f32=True, state_doc="Units: those of the law module (float32).",
            exp_neg=exp_neg_c() if any(n.op == "expn" for n in g.nodes) else "",
            init_values=[(d.name, c_float(d.init)) for d in g.states if d.init != 0.0],
            **self._common_context(profile, D, c_context_f32(D)))

    def extra_files(self, profile: Profile) -> dict[str, str]:
        return {}

    def twin(self, profile: Profile, design=None):
        from .law.f32 import F32Twin

        return F32Twin(design if design is not None else self.design(profile))

    def diff(self, a, b) -> int:
        from .law.f32 import ulp_diff

        if isinstance(a, tuple):
            return max((self.diff(x, y) for x, y in zip(a, b)), default=0)
        if isinstance(a, int):
            return abs(a - b)
        return ulp_diff(a, b)

    def plain(self, x):
        if isinstance(x, tuple):
            return [self.plain(y) for y in x]
        return int(x) if isinstance(x, int) else float(x)


def _law_file(path: str) -> str:
    """The law file as the generated header names it: its path inside the package, or its file name."""
    from pathlib import Path

    p = Path(path)
    parts = p.parts
    return "/".join(parts[parts.index("codegen"):]) if "codegen" in parts and "laws" in parts else p.name


#: the numeric formats a law module may list in its NUMERICS
NUMERICS = ("f32", "fixed")


def numerics_for(profile: Profile) -> tuple[str, ...]:
    """The numeric formats the profile's law has a generated variant in."""
    from .law.design import law_spec
    from .law.trace import load_module

    return tuple(n for n in getattr(load_module(law_spec(profile)), "NUMERICS", ("fixed",)) if n in NUMERICS)


def variant_for(profile: Profile) -> Variant:
    """The variant object for the profile's numeric format and law module."""
    from .law.design import law_spec
    from .law.trace import load_module

    spec = law_spec(profile)
    mod = load_module(spec)
    if profile.numeric in getattr(mod, "NUMERICS", ("fixed",)) and profile.numeric == "fixed":
        return LawFixed("fixed", spec, "", "law", (), "LSB", "python_fixed", on_arm=True, title=str(mod.TITLE))
    if profile.numeric in getattr(mod, "NUMERICS", ("fixed",)) and profile.numeric == "f32":
        return LawF32("f32", spec, "", "law", ("-ffp-contract=off", "-Wdouble-promotion"),
                      "float32 ulp (bit-identical)", "python_f32", sig_ctype="float", on_arm=True,
                      title=str(mod.TITLE))
    raise ProfileError(f"no generated variant for numeric = {profile.numeric!r} of law {mod.NAME!r}; "
                       f"use one of {list(getattr(mod, 'NUMERICS', ('fixed',)))}")
