"""One object per generated-controller variant: what a variant needs is found here, not in branches.

A variant is a point on two axes: the numeric format (``fixed`` Q formats, or ``f32``
float32) and the controller law (``abc``: the paper's; ``pid``: the PID baseline, fixed point).
`variant_for(profile)` picks the object from the profile's ``numeric`` (and ``controller``)
keys.  Each object knows its design (ranges and formats, or float32 constants), its Python
twin, the templates it renders (`templates_to_render`) and their context (`context`, the
view model: templates hold little logic), the state struct's fields (from
codegen/contract.py), its host compile flags, how lockstep compares two states, and the
host adapter kind that puts it behind the float controllers' interface (host/controllers.py
wraps it: codegen imports nothing of host).  Adding a variant is adding an object here and its
templates; a law module needs neither (LawFixed serves every one).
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


# What each state field is (the units of the fixed variant are filled in from the design)
FIELD_DOC = {
    "started": "0 until the first sample", "sat_events": "arithmetic saturation events (0 when the formats hold)",
    "input_clamps": "inputs clamped to the sensor range", "z": "depth estimate", "v": "rate estimate",
    "a": "acceleration estimate", "r": "shaped set-point", "r1": "its rate", "r2": "its acceleration",
    "theta": "Theta-hat", "dm": "D_m-hat", "zm": "depth input after the range clamp, µm",
    "zd": "set-point input after the range clamp, µm", "e": "e", "e1": "e'", "e2": "e''", "s": "s",
    "s_eps": "s_eps", "satv": "sat(s/epsilon)", "mu": "memberships, input-major", "w_sum": "sum of rule weights",
    "xi": "basis Xi", "fz": "Theta-hat^T Xi", "u_c0": "u_c0", "u_c": "after dead-zone translation",
    "u": "after saturation", "pwm": "PWM pulse, µs", "norm": "||Theta-hat|| before projection",
    "projected": "1 if the projection acted this step",
    "gains": "run-time gains: the law's gains, then what is derived from them (ABC_G* in abc_config.h)",
}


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


def fixed_gain_context(profile: Profile, d) -> dict:
    """The run-time gains of a fixed-point design (codegen/fixed_design.py RuntimeGain) for the templates."""
    from .fixedpoint import f32_bits_of

    slots = [dict(key=k, value=f"{profile.gain_value(k):g}", lo=f"{profile.gain_box(k)[0]:g}",
                  hi=f"{profile.gain_box(k)[1]:g}") for k in d.slots]
    rules = [dict(name=g.name, slot=d.slots.index(g.source), power=g.power, fc=g.fc, frac=g.frac, cq=g.cq,
                  doc=g.doc, q_default=g.q_default, q_max=g.q_max) for g in d.gains.values()]
    assert all(0 <= r["fc"] < 256 and 0 <= r["frac"] < 256 for r in rules)
    return dict(gain_slots=slots, gain_rules=rules, box_bits=True,
                gain_default_bits=", ".join(f"0x{f32_bits_of(profile.gain_value(k)):08X}u" for k in d.slots),
                **tunable_context(profile, d.slots))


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
        """The C struct's fields in contract order, with their C types and documented units."""
        n_memb = len(profile.fuzzy_inputs) * profile.fuzzy_sets
        lengths = contract.state_lengths(profile.n_rules, n_memb, self.law, design.n_gains)
        units = self.field_units(design)
        docs = {**FIELD_DOC, **self.field_docs()}
        out = []
        for f in contract.state_for(self.law):
            k = lengths[f.name]
            doc = docs[f.name] + (f", {units[f.name]}" if f.name in units else "")
            out.append(Field(f.name, f.ctype(self.sig_ctype), f"[{k}]" if k else "", doc, k))
        return out

    def field_units(self, design) -> dict[str, str]:
        return {}

    def field_docs(self) -> dict[str, str]:
        """What a field means where this law's meaning differs from FIELD_DOC's."""
        return {}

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


class FixedABC(Variant):
    """The paper's ABC in int32 Q formats (codegen/fixed_design.py, docs/fixed-point.md)."""

    def design(self, profile: Profile):
        from .fixed_design import design

        return design(profile)

    def templates_to_render(self) -> dict[str, str]:
        return {"abc_config.h": "abc_config.h.j2", "abc_controller.h": "abc_controller.h.j2",
                "abc_controller.c": "abc_controller.c.j2", "abc_app_config.h": "abc_app_config.h.j2",
                "abc_law.h": "abc_law_abc.h.j2"}

    def field_units(self, d) -> dict[str, str]:
        f = d.signals
        q = {k: f"Q.{f[k].frac}" for k in ("z", "v", "a", "theta", "dm", "e", "e1", "e2", "s", "mu", "u")}
        return {"z": f"{q['z']} µm", "v": f"{q['v']} µm/s", "a": f"{q['a']} µm/s^2", "r": f"{q['z']} µm",
                "r1": f"{q['v']} µm/s", "r2": f"{q['a']} µm/s^2", "theta": f"{q['theta']} µs", "dm": f"{q['dm']} µs",
                "e": f"{q['e']} L", "e1": f"{q['e1']} L/s", "e2": f"{q['e2']} L/s^2", "s": f"{q['s']} L/s^2",
                "s_eps": f"{q['s']} L/s^2", "satv": "Q.30", "mu": q["mu"], "w_sum": q["mu"], "xi": "Q.30",
                "fz": f"{q['u']} µs", "u_c0": f"{q['u']} µs", "u_c": f"{q['u']} µs", "u": f"{q['u']} µs",
                "norm": f"Q.{f['theta'].frac - d.ints['PROJ_SH']} µs"}

    def context(self, profile: Profile, d) -> dict:
        from .generate import c_int, rate_literal

        ints = d.ints
        scalar_ints = [(k, v) for k, v in sorted(ints.items())
                       if isinstance(v, int) and k not in ("N_IN", "N_SETS", "N_RULES", "COMP")]
        table = [f"{x >> ints['EXP_S']}u" for x in d.exp_table]  # uint16: the values >> EXP_S (exact)
        assert all((x >> ints["EXP_S"]) << ints["EXP_S"] == x and 0 <= x >> ints["EXP_S"] < 1 << 16
                   for x in d.exp_table)
        n_in = ints["N_IN"]
        return dict(
            profile=profile, rate_hz=rate_literal(profile), ints=ints, signals=list(d.signals.values()),
            consts=list(d.consts.values()), scalar_ints=scalar_ints,
            exp_rows=[", ".join(table[i:i + 8]) + "," for i in range(0, len(table), 8)],
            centres=[", ".join(c_int(x) for x in row) for row in ints["CENTRES"]],
            inv_sigma=", ".join(c_int(d.c(f"INV_SIG{i}")) for i in range(n_in)),
            inv_sigma_shift=", ".join(str(ints[f"SH_X_D{i}"]) + "u" for i in range(n_in)),
            input_src=", ".join(f"{x}u" for x in ints["IN_SRC"]),
            state_fields=self.state_fields(profile, d), state_doc="Q formats: abc_config.h.",
            plain={"MEMB": False, "THETA": False, **d.plain},
            **fixed_gain_context(profile, d),
        )

    def extra_files(self, profile: Profile) -> dict[str, str]:
        from .resources import codegen_dir

        return {"abc_fixed.h": (codegen_dir() / "c" / "abc_fixed.h").read_text()}


class FixedABCX(FixedABC):
    """The extended ABC ([extensions]) in int32 Q formats: the ABC's design, twin and template with
    the extension stages switched on (codegen/fixed_design.py `_design_ext`, fixed_reference FixedABCX)."""

    def field_units(self, d) -> dict[str, str]:
        f = d.signals
        return {**super().field_units(d), "b": f"Q.{f['b'].frac} µs", "e_prev": f"Q.{f['e'].frac} L",
                "e1_prev": f"Q.{f['e1'].frac} L/s", "dl": f"Q.{f['dl'].frac} L/s"}

    def field_docs(self) -> dict[str, str]:
        return {"b": "trim b-hat", "e_prev": "e of the previous step", "e1_prev": "e' of the previous step",
                "dl": "adaptation step (increment of the integral of s_eps)", "clipped": "1 if the command clip acted"}

    def context(self, profile: Profile, d) -> dict:
        ctx = super().context(profile, d)
        ctx["ext"] = True
        return ctx


F32_CONST_DOC = {
    "UM": "µm -> m", "DT": "control period, s", "DT2H": "dt^2 / 2", "EST_G": "estimator gain g",
    "EST_H": "estimator gain h / dt", "EST_K": "estimator gain 2 k / dt^2", "WN2": "shaping wn^2",
    "TWO_WN": "shaping 2 wn", "INV_L": "1 / length unit, 1/m", "TWO_LAM": "2 lambda", "LAM2": "lambda^2",
    "EPS": "epsilon", "INV_EPS": "1 / epsilon", "DT_GAMMA": "dt gamma", "DT_KAPPA": "dt kappa",
    "OM1": "Omega1, µs", "OM2": "Omega2, µs", "U_L": "dead-zone u_l, µs", "U_R": "dead-zone u_r, µs",
    "U_CL": "saturation u_cl, µs", "U_CR": "saturation u_cr, µs", "THETA0": "Theta-hat(0), µs",
    "DM0": "D_m-hat(0), µs", "LN2_HI": "ln 2, high part", "LN2_LO": "ln 2, low part", "INV_LN2": "1 / ln 2",
}


class F32ABC(Variant):
    """The paper's ABC in float32 for the M4F's FPU (codegen/f32_reference.py, docs/f32.md)."""

    def design(self, profile: Profile):
        from .f32_reference import f32_design

        return f32_design(profile)

    def templates_to_render(self) -> dict[str, str]:
        return {"abc_config.h": "abc_config_f32.h.j2", "abc_controller.h": "abc_controller.h.j2",
                "abc_controller.c": "abc_controller_f32.c.j2", "abc_app_config.h": "abc_app_config.h.j2",
                "abc_law.h": "abc_law_abc.h.j2"}

    def field_units(self, d) -> dict[str, str]:
        return {"z": "m", "v": "m/s", "a": "m/s^2", "r": "m", "r1": "m/s", "r2": "m/s^2", "theta": "µs", "dm": "µs",
                "e": "L", "e1": "L/s", "e2": "L/s^2", "s": "L/s^2", "s_eps": "L/s^2", "fz": "µs", "u_c0": "µs",
                "u_c": "µs", "u": "µs", "norm": "µs"}

    def state_fields(self, profile: Profile, design) -> list[Field]:
        out = super().state_fields(profile, design)
        return [Field(f.name, f.ctype, f.dims, "always 0 (no saturating arithmetic in f32)", f.length)
                if f.name == "sat_events" else f for f in out]

    def context(self, profile: Profile, d) -> dict:
        from .f32_reference import EXP_COEFFS, c_float
        from .generate import rate_literal

        pw = [c_float(x) + "," for x in d.pow2_neg]
        slots = [dict(key=k, value=f"{profile.gain_value(k):g}", lo=f"{profile.gain_box(k)[0]:g}",
                      hi=f"{profile.gain_box(k)[1]:g}") for k in d.slots]
        return dict(
            gain_slots=slots, gain_derived=[(n, F32_CONST_DOC[n]) for n in d.DERIVED],
            gain_defaults=", ".join(c_float(x) for x in d.defaults), box_bits=False,
            **tunable_context(profile, d.slots),
            profile=profile, rate_hz=rate_literal(profile), ints=d.ints,
            f32_consts=[(n, c_float(v), F32_CONST_DOC[n]) for n, v in d.consts.items()],
            centres=[", ".join(c_float(x) for x in row) for row in d.centres],
            inv_sigma=", ".join(c_float(x) for x in d.inv_sigma), input_src=", ".join(f"{x}u" for x in d.ints["IN_SRC"]),
            pow2_rows=[" ".join(pw[i:i + 4]) for i in range(0, len(pw), 4)],
            exp_coeffs=[c_float(c) for c in EXP_COEFFS], state_fields=self.state_fields(profile, d),
            state_doc="Units: abc_config.h (float32: metres, µs, length units L).",
        )

    def diff(self, a, b) -> int:
        from .f32_reference import ulp_diff

        if isinstance(a, tuple):
            return max((self.diff(x, y) for x, y in zip(a, b)), default=0)
        if isinstance(a, int):
            return abs(a - b)
        return ulp_diff(a, b)

    def plain(self, x):
        if isinstance(x, tuple):
            return [self.plain(y) for y in x]
        return int(x) if isinstance(x, int) else float(x)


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
        return dict(profile=profile, rate_hz=rate_literal(profile), title=g.title, law_file=_law_file(g.path),
                    neutral=int(round(profile.neutral_us)), z_lo=int(zd.lo), z_hi=int(zd.hi),
                    gain_slots=[dict(key=t.key, value=f"{t.default:g}", lo=f"{t.lo:g}", hi=f"{t.hi:g}") for t in tun],
                    state_fields=self.state_fields(profile, D), array=contract.telemetry_for(self.law),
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
        return F32ABC.diff(self, a, b)

    def plain(self, x):
        return F32ABC.plain(self, x)


def _law_file(path: str) -> str:
    """The law file as the generated header names it: its path inside the package, or its file name."""
    from pathlib import Path

    p = Path(path)
    parts = p.parts
    return "/".join(parts[parts.index("codegen"):]) if "codegen" in parts and "laws" in parts else p.name


VARIANTS: dict[tuple[str, str], Variant] = {
    ("fixed", "abc"): FixedABC("fixed", "abc", "codegen.fixed_reference:FixedABC", "fixed",
                               (), "LSB", "python_fixed", on_arm=True),
    ("f32", "abc"): F32ABC("f32", "abc", "codegen.f32_reference:F32ABC", "f32",
                           ("-ffp-contract=off", "-Wdouble-promotion"), "float32 ulp (bit-identical)", "python_f32",
                           sig_ctype="float", on_arm=True),
    ("fixed", "abcx"): FixedABCX("fixed", "abcx", "codegen.fixed_reference:FixedABCX", "fixed",
                                 (), "LSB", "python_fixed", on_arm=True),
}


NUMERICS = tuple(sorted({n for n, _ in VARIANTS}))


def numerics_for(profile: Profile) -> tuple[str, ...]:
    """The numeric formats the profile's law has a generated variant in."""
    from .law.design import law_spec
    from .laws import BUNDLED

    spec = law_spec(profile)
    if spec in BUNDLED or spec.endswith(".py"):
        from .law.trace import load_module

        return tuple(n for n in getattr(load_module(spec), "NUMERICS", ("fixed",)) if n in ("fixed", "f32"))
    return tuple(sorted({n for n, law in VARIANTS if law == profile.law}))


def variant_for(profile: Profile) -> Variant:
    """The variant object for the profile's numeric format and controller law."""
    key = (profile.numeric, profile.law)
    from .law.design import law_spec
    from .laws import BUNDLED

    spec = law_spec(profile)
    if spec in BUNDLED or spec.endswith(".py"):
        from .law.trace import load_module

        mod = load_module(spec)
        if profile.numeric in getattr(mod, "NUMERICS", ("fixed",)) and profile.numeric == "fixed":
            return LawFixed("fixed", spec, "", "law", (), "LSB", "python_fixed", on_arm=True,
                            title=str(mod.TITLE))
        if profile.numeric in getattr(mod, "NUMERICS", ("fixed",)) and profile.numeric == "f32":
            return LawF32("f32", spec, "", "law", ("-ffp-contract=off", "-Wdouble-promotion"),
                          "float32 ulp (bit-identical)", "python_f32", sig_ctype="float", on_arm=True,
                          title=str(mod.TITLE))
        raise ProfileError(f"no generated variant for numeric = {profile.numeric!r} of law {mod.NAME!r}; "
                           f"use one of {list(getattr(mod, 'NUMERICS', ('fixed',)))}")
    try:
        return VARIANTS[key]
    except KeyError:
        raise ProfileError(f"no generated variant for numeric = {key[0]!r}, controller = {key[1]!r}; "
                           f"use one of {sorted(VARIANTS)}") from None
