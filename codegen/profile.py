"""Controller profiles: load, validate and hash a profile TOML.

A profile holds everything that goes into the firmware (gains, bounds, dead-zone
breakpoints, fuzzy sets, estimator, reference shaping, loop rate, numeric format, and the
control law the generator builds: top-level `controller = "abc" | "pid"`, "abc" when absent).
Validation is strict: a missing key, an unknown key or a value out of its domain is
refused with one line that names the key and says how to fix it.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import AbcDepthError
from .resources import codegen_dir

PROFILE_DIR = codegen_dir() / "profiles"


class ProfileError(AbcDepthError):
    """A profile (or plant file) that cannot be used; the message names the key."""


from .laws import BUNDLED as BUNDLED_LAWS  # noqa: E402  (a plain table: no import of the law language)

# --- schema -----------------------------------------------------------------
# Each leaf is (kind, rule) where kind is one of "str", "bool", "num", "pos",
# "nonneg", "pair", "list_str", "matrix", "list_pos", "list_sysid", "enum:a|b".
SCHEMA: dict[str, Any] = {
    "name": "str",
    "numeric": "enum:fixed|f32",
    # a bundled law module (codegen/laws)
    "controller": "enum:" + "|".join(BUNDLED_LAWS),
    "law": "str",                 # a law file of the user's (path, relative to the profile): overrides controller
    "loop": {"rate_hz": "pos"},
    "units": {"length_unit_m": "pos"},
    "thruster": {
        "neutral_us": "pos",
        "deadzone_us": "pair",
        "saturation_us": "pair",
        "deadzone_compensation": "bool",
    },
    "estimator": {"bandwidth_hz": "pos"},
    "reference": {"shaping": "enum:filter|step", "natural_frequency_rad_s": "pos"},
    "sensor": {
        "depth_range_m": "pair",
        "model": "enum:30BA|02BA",
        "osr": "pos_int",
        "fluid_density_kg_m3": "pos_int",
        "surface_pressure_pa": "pos_int",
    },
    "firmware": {"arming_s": "nonneg", "pwm_frame_hz": "pos_int", "sample_timeout_periods": "pos_int",
                 "start_armed": "bool", "setpoint_range_m": "pair"},
    "telemetry": {"rate_hz": "pos", "baud": "pos_int", "link_share": "pos", "system_id": "pos_int",
                  "gcs_system_ids": "list_sysid", "radio_bytes_per_s": "pos"},
    "gate": {"max_speed_m_s": "pos", "max_accel_m_s2": "pos", "noise_m": "pos", "max_rejects": "pos_int"},
    "bus": {"retries": "nonneg_int", "fail_periods": "pos_int"},
    "ardusub": {
        "pos_p": "pos",
        "vel_p": "pos",
        "acc_p": "pos",
        "acc_i": "nonneg",
        "acc_d": "nonneg",
        "acc_imax": "pos",
        "acc_filter_hz": "pos",
        "throttle_filter_hz": "pos",
        "speed_max_m_s": "pos",
        "pwm_span_us": "pos",
    },
}

#: top-level keys that may be absent, with the value an absent key means (the hash covers the file as written)
OPTIONAL = {"controller": "abc", "law": ""}
#: keys inside a table that may be absent, with the value an absent key means:
#: [telemetry] radio_bytes_per_s, what the radio carries over the air, sustained (docs/sources.md,
#: Telemetry: YL-100 radio estimate: about 300 B/s at a 2.4 kbps air rate)
OPTIONAL_IN = {("telemetry", "gcs_system_ids"): [255], ("telemetry", "radio_bytes_per_s"): 300}
#: at most this many ground-station system ids (a small array in the firmware)
MAX_GCS_SYSIDS = 8

#: sections that may be absent or partial, with the value each absent key means (docs/firmware.md,
#: "The sample gate" and "Bus errors"): a profile written before them stays valid and keeps its hash.
#: - gate.max_speed_m_s 1.0: above any vertical speed of this vehicle class (the paper vehicle's
#:   full-thrust terminal speed is about 0.2 m/s; a BlueROV2-class ROV about 1 m/s);
#: - gate.max_accel_m_s2 2.0: full thrust over (mass + added mass) is about 0.16 m/s^2 here; a
#:   1 m, 5 s swell heaves the surface at 0.8 m/s^2;
#: - gate.noise_m 0.002: one standard deviation of the depth reading (MS5837-30BA at OSR 4096:
#:   0.2 mbar, 2 mm of water);
#: - gate.max_rejects 5: consecutive rejected samples (about 0.1 s of prediction) = sensor fault;
#: - bus.retries 2: a failed transfer is tried again on the next 2 superloop passes;
#: - bus.fail_periods 2: control periods in a row without a sample because of bus errors before
#:   the failsafe; the controller then holds a sample at most 2 periods + one sensor cycle
#:   (about 120 ms at 20 Hz, within 150 ms).
#: the optional [calibration] table (the thruster/vehicle calibration, codegen/calibration.py)
SCHEMA["calibration"] = {
    "min_depth_m": "nonneg",       # the depth envelope the procedure runs in: shallowest, m
    "max_depth_m": "pos",          # deepest, m
    "margin_m": "pos",             # a depth-hold (recovery) starts when the depth comes this close to an edge
    "settle_s": "pos",             # time at each PWM stair, s
    "step_us": "pos",              # largest PWM step between stairs, µs
    "hold_s": "pos",               # depth hold between stair pairs, s
    "start_hold_s": "pos",         # depth hold before the first stair, s
    "link_timeout_s": "pos",       # no ground-station heartbeat for this long: abort, s
    "recovery_timeout_s": "pos",   # a recovery that does not reach the centre band in this time: abort, s
    "max_duration_s": "pos",       # the whole procedure, recoveries included, s
}
CALIBRATION_DEFAULTS = {"min_depth_m": 0.5, "max_depth_m": 3.0, "margin_m": 0.5, "settle_s": 3.0, "step_us": 6.0,
                        "hold_s": 5.0, "start_hold_s": 8.0, "link_timeout_s": 3.0, "recovery_timeout_s": 30.0,
                        "max_duration_s": 180.0}
OPTIONAL_SECTIONS = {
    "gate": {"max_speed_m_s": 1.0, "max_accel_m_s2": 2.0, "noise_m": 0.002, "max_rejects": 5},
    "bus": {"retries": 2, "fail_periods": 2},
    "calibration": CALIBRATION_DEFAULTS,
}

#: the optional [extensions] section (docs/model.md, "The extended ABC"): every key defaults to the
#: paper's law, so a profile without the section (paper.toml) is the published law bit for bit.
#: Each entry: (kind, default).  `feedforward` applies to every law; the others to the ABC.
EXTENSIONS: dict[str, tuple[str, Any]] = {
    "adaptation": ("enum:integral|increment", "integral"),  # integrate s_eps dt, or the increments of e', e
    "projection": ("enum:ball|box", "ball"),                # ||Theta|| <= omega1, or every |theta_i| <= omega1
    "leakage_per_s": ("nonneg", 0.0),                       # sigma-modification of Theta-hat toward 0
    "trim": ("bool", False),                                # a bounded trim term b-hat (hover authority)
    "trim_gamma": ("nonneg", 0.0),                          # its adaptation rate (as gamma)
    "omega0_us": ("nonneg", 0.0),                           # |b-hat| <= omega0
    "clip_command": ("bool", False),                        # u_c0 clipped to [-(u_l - u_cl), u_cr - u_r]
    "antiwindup": ("bool", False),                          # increment form: no lambda^2 e dt while clipped that way
    "feedforward": ("bool", False),                         # shaped set-point's r', r'' through a model
    "ff_mass_kg": ("nonneg", 0.0),                          # nominal model: (m + m_a) r'' + d_l r' ...
    "ff_damping_n_s_per_m": ("nonneg", 0.0),
    "ff_gain_n_per_us": ("pos", 0.06),                      # ... / g_r -> µs
    "ff_adapt_gamma": ("nonneg", 0.0),                      # the ABC adapts the model's scale c-hat in [0, 2] (0: fixed)
}
EXT_DEFAULTS = {k: v for k, (_, v) in EXTENSIONS.items()}


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_leaf(where: str, kind: str, v: Any, src: str) -> None:
    """Check one value against its schema kind; raise ProfileError naming `where`."""

    def bad(msg: str) -> ProfileError:
        return ProfileError(f"{src}: {where} {msg}")

    if kind == "str":
        if not isinstance(v, str) or not v:
            raise bad(f"must be a non-empty string (got {v!r})")
    elif kind.startswith("enum:"):
        opts = kind[5:].split("|")
        if v not in opts:
            raise bad(f"must be one of {', '.join(repr(o) for o in opts)} (got {v!r})")
    elif kind == "bool":
        if not isinstance(v, bool):
            raise bad(f"must be true or false (got {v!r})")
    elif kind in ("num", "pos", "nonneg"):
        if not _is_num(v):
            raise bad(f"must be a finite number (got {v!r})")
        if kind == "pos" and not v > 0:
            raise bad(f"must be > 0 (got {v!r}); use a positive value")
        if kind == "nonneg" and v < 0:
            raise bad(f"must be >= 0 (got {v!r})")
    elif kind == "nonneg_int":
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise bad(f"must be an integer >= 0 (got {v!r})")
    elif kind == "pos_int":
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise bad(f"must be a positive integer (got {v!r})")
    elif kind == "pair":
        if not (isinstance(v, list) and len(v) == 2 and all(_is_num(x) for x in v)):
            raise bad(f"must be a list of two numbers [low, high] (got {v!r})")
        if not v[0] < v[1]:
            raise bad(f"must be [low, high] with low < high (got {v!r})")
    elif kind == "list_str":
        if not (isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
            raise bad(f"must be a non-empty list of strings (got {v!r})")
    elif kind == "list_sysid":
        if not (isinstance(v, list) and 1 <= len(v) <= MAX_GCS_SYSIDS
                and all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 255 for x in v)):
            raise bad(f"must be a list of 1 to {MAX_GCS_SYSIDS} MAVLink system ids 1..255 (got {v!r})")
        if len(set(v)) != len(v):
            raise bad(f"lists a system id twice (got {v!r})")
    elif kind == "list_pos":
        if not (isinstance(v, list) and v and all(_is_num(x) and x > 0 for x in v)):
            raise bad(f"must be a non-empty list of positive numbers (got {v!r})")
    elif kind == "matrix":
        if not (isinstance(v, list) and v and all(isinstance(r, list) and r and all(_is_num(x) for x in r) for r in v)):
            raise bad(f"must be a list of lists of numbers (got {v!r})")
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)


def check_schema(data: dict, schema: dict, src: str, prefix: str = "") -> None:
    """Refuse missing and unknown keys, then check every leaf."""
    for key in data:
        if key not in schema:
            where = f"[{prefix}] {key}" if prefix else key
            known = ", ".join(sorted(schema))
            raise ProfileError(f"{src}: unknown key {where}; known keys here: {known}")
    for key, kind in schema.items():
        where = f"[{prefix}] {key}" if prefix else f"[{key}]" if isinstance(kind, dict) else key
        if key not in data and not prefix and key in OPTIONAL:
            continue
        if key not in data and (prefix, key) in OPTIONAL_IN:
            continue
        if not prefix and key in OPTIONAL_SECTIONS:
            if key not in data:
                continue
            if not isinstance(data[key], dict):
                raise ProfileError(f"{src}: {where} must be a table")
            full = dict(OPTIONAL_SECTIONS[key])
            full.update(data[key])
            check_schema(full, kind, src, key)
            continue
        if key not in data:
            raise ProfileError(f"{src}: missing key {where}; add it (see codegen/profiles/paper.toml)")
        if isinstance(kind, dict):
            if not isinstance(data[key], dict):
                raise ProfileError(f"{src}: {where} must be a table")
            check_schema(data[key], kind, src, key)
        else:
            check_leaf(where, kind, data[key], src)


@dataclass(frozen=True)
class Profile:
    """A validated controller profile (all lengths in the TOML's units; PWM in µs)."""

    name: str
    numeric: str
    rate_hz: float
    length_unit_m: float
    neutral_us: float
    u_l: float
    u_r: float
    u_cl: float
    u_cr: float
    deadzone_compensation: bool
    estimator_bandwidth_hz: float
    reference_shaping: str
    reference_wn: float
    depth_range_m: tuple[float, float]
    sensor: dict = field(hash=False, compare=False)
    firmware: dict = field(hash=False, compare=False)
    telemetry: dict = field(hash=False, compare=False)
    ardusub: dict = field(hash=False, compare=False)
    gate: dict = field(default_factory=lambda: dict(OPTIONAL_SECTIONS["gate"]), hash=False, compare=False)
    bus: dict = field(default_factory=lambda: dict(OPTIONAL_SECTIONS["bus"]), hash=False, compare=False)
    calibration: dict = field(default_factory=lambda: dict(CALIBRATION_DEFAULTS), hash=False, compare=False)
    controller: str = "abc"  # the control law the generator builds: "abc" (the paper's) or a bundled law module
    law_path: str = ""       # a law file of the user's (`law = "..."` or --law), resolved; "" for none
    ext: dict = field(default_factory=lambda: dict(EXT_DEFAULTS), hash=False, compare=False)
    tunable: tuple = ()      # the [tunable] gains (Tunable), in the law's index order
    source: str = ""
    base: str = field(default="", hash=False, compare=False)   # the profile file's directory (relative law paths)
    sha256: str = ""
    raw: dict = field(default_factory=dict, hash=False, compare=False, repr=False)

    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz

    @property
    def extended(self) -> bool:
        """True when an ABC extension other than the feed-forward is switched on (not the paper's law)."""
        return any(self.ext[k] != EXT_DEFAULTS[k] for k in EXTENSIONS if not k.startswith("ff"))

    @property
    def law(self) -> str:
        """The law module the profile flies: a bundled law's name ("abc", "pid", "adrc") or the path of
        the user's law file (`law = ...`)."""
        return self.law_path or self.controller

    def gain_value(self, key: str) -> float:
        """The profile's value of the law's gain `key` ("lambda", "kp", "trim_gamma", ...): the value the
        law module's trace bound the tunable to."""
        t = next((t for t in self.tunable if t.key == key), None)
        if t is None:
            raise KeyError(key)
        return t.default

    def gain_box(self, key: str) -> tuple[float, float]:
        """[lo, hi] of gain `key`: its [tunable] box, or (value, value) for a gain that cannot change."""
        t = next((t for t in self.tunable if t.key == key), None)
        v = self.gain_value(key)
        return (t.lo, t.hi) if t is not None else (v, v)

    def with_changes(self, **sections: dict) -> "Profile":
        """A new validated profile with some keys replaced, e.g. gains={"lambda": 1.0}."""
        data = _deep_copy(self.raw)
        for sec, vals in sections.items():
            if isinstance(vals, dict):
                data.setdefault(sec, {}).update(vals)
            else:
                data[sec] = vals
        return profile_from_dict(data, src=f"{self.source} (modified)", base=self.base)


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def canonical_hash(data: dict) -> str:
    """SHA-256 of a canonical rendering of the profile data (key order does not matter)."""
    import json

    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _check_extensions(ext: Any, src: str) -> dict:
    """The [extensions] table with every absent key at its default (the paper's law)."""
    if not isinstance(ext, dict):
        raise ProfileError(f"{src}: [extensions] must be a table")
    for key in ext:
        if key not in EXTENSIONS:
            raise ProfileError(f"{src}: unknown key [extensions] {key}; known keys here: {', '.join(sorted(EXTENSIONS))}")
    out = dict(EXT_DEFAULTS)
    for key, v in ext.items():
        check_leaf(f"[extensions] {key}", EXTENSIONS[key][0], v, src)
        out[key] = float(v) if EXTENSIONS[key][0] in ("num", "pos", "nonneg") else v
    if out["trim"] and out["omega0_us"] <= 0:
        raise ProfileError(f"{src}: [extensions] trim = true needs omega0_us > 0")
    if out["antiwindup"] and not (out["clip_command"] and out["adaptation"] == "increment"):
        raise ProfileError(f"{src}: [extensions] antiwindup = true needs clip_command = true and adaptation = \"increment\"")
    if out["leakage_per_s"] >= 1.0:
        raise ProfileError(f"{src}: [extensions] leakage_per_s must be below 1/s (got {out['leakage_per_s']:g})")
    if out["feedforward"] and out["ff_mass_kg"] <= 0:
        raise ProfileError(f"{src}: [extensions] feedforward = true needs ff_mass_kg > 0")
    return out


@dataclass(frozen=True)
class Tunable:
    """One gain that may change in flight: its [tunable] key, parameter id, box [lo, hi] and the
    profile's value (the default). docs/model.md, "Tunable gains"."""

    key: str
    param: str
    lo: float
    hi: float
    default: float


def _check_tunable(tun: Any, prof: "Profile", src: str) -> tuple[Tunable, ...]:
    """The [tunable] table: every key a tunable of a bundled law module (or of the profile's law file),
    each box checked by the law that declares it (codegen/law/graph.py Law.tunable).  The tunables of
    the profile's own law are returned, in its index order; the others are checked and kept for the
    other laws (a profile carries [gains] and [pid] alike, and `controller` picks the law)."""
    if not isinstance(tun, dict):
        raise ProfileError(f"{src}: [tunable] must be a table of gain = [lo, hi]")
    law_tun = _law_tunables(prof, src)
    for key in tun:
        if key not in law_tun:
            raise ProfileError(f"{src}: unknown key [tunable] {key}; known keys here: {', '.join(law_tun)}")
    own = _law_of(prof)
    return tuple(Tunable(d.name, d.param_id, d.box[0], d.box[1], d.value) for d in law_tun.values() if d.law == own)


def _law_tunables(prof: "Profile", src: str) -> dict:
    """The tunables of the bundled law modules, traced on this profile (codegen/law): key -> declaration
    (with `.law`, the law's name).  The law profile's own law must trace; the others are skipped when
    they do not (a profile need not carry another law's sections)."""
    from .law.design import graph
    from .law.graph import LawError, TunableBoxError

    out: dict = {}
    laws = ([prof.law_path] if prof.law_path else []) + list(BUNDLED_LAWS)
    own = _law_of(prof)
    for law in laws:
        try:
            g = graph(prof, law)
        except TunableBoxError as e:
            raise ProfileError(f"{src}: {e}") from None
        except LawError as e:
            if law == own:
                raise ProfileError(f"{src}: {e}") from None
            continue
        for d in g.decls("tunable"):
            if law == own or d.name not in out:
                d.law = law
                out[d.name] = d
    return out


def profile_from_dict(data: dict, src: str = "profile", base: str = "") -> Profile:
    """Validate a parsed profile and return a Profile; raise ProfileError on the first problem.
    `base`: the directory a relative `law` path is taken from (the profile file's)."""
    ext_raw = data.get("extensions", {})
    tun_raw = data.get("tunable", {})
    # tables no schema here knows may belong to the law (its parameters' sections): checked after
    # the law is traced (_check_law_sections)
    # [preview]: the schedule generator's section, checked by host.preview (docs/preview.md)
    law_path = _law_path(data.get("law", ""), base, src)
    mods = _law_modules(law_path)
    owned = {sec for mod in mods.values() for sec in (getattr(mod, "SECTIONS", None) or {})}
    outside = ("extensions", "tunable", "preview")
    law_sections = {k for k, v in data.items() if k not in SCHEMA and k not in outside
                    and k not in owned and isinstance(v, dict)}
    check_schema({k: v for k, v in data.items() if k not in outside and k not in law_sections
                  and k not in owned}, SCHEMA, src)
    ext = _check_extensions(ext_raw, src)
    th = data["thruster"]
    u_l, u_r = th["deadzone_us"]
    u_cl, u_cr = th["saturation_us"]
    if not (u_cl < u_l < 0.0 < u_r < u_cr):
        raise ProfileError(
            f"{src}: [thruster] deadzone_us {th['deadzone_us']} must lie strictly inside saturation_us "
            f"{th['saturation_us']} with u_l < 0 < u_r; widen saturation_us or narrow deadzone_us"
        )
    span = (u_cr - u_r) + (u_l - u_cl)
    if ext["trim"] and ext["omega0_us"] > span + 1e-12:
        raise ProfileError(f"{src}: [extensions] omega0_us = {ext['omega0_us']:g} µs exceeds (u_cr - u_r) + (u_l - u_cl) "
                           f"= {span:g} µs (the span of u_c0 the clip allows); lower it")
    rate = data["loop"]["rate_hz"]
    if data["estimator"]["bandwidth_hz"] >= rate / 4:
        raise ProfileError(f"{src}: [estimator] bandwidth_hz must be below rate_hz / 4 = {rate / 4:g}")
    lo, hi = data["sensor"]["depth_range_m"]
    if lo < -1.0:
        raise ProfileError(f"{src}: [sensor] depth_range_m low end must be >= -1 m")
    sen = data["sensor"]
    osrs = (256, 512, 1024, 2048, 4096) + ((8192,) if sen["model"] == "02BA" else ())
    if sen["osr"] not in osrs:
        raise ProfileError(f"{src}: [sensor] osr = {sen['osr']} is not one of {', '.join(map(str, osrs))} for the {sen['model']}")
    from .contract import sensor_cycle_us  # the MS5837 timing's one home is the driver's header

    cycle_us = sensor_cycle_us(sen["osr"])
    if cycle_us > 1e6 / rate:
        raise ProfileError(
            f"{src}: [loop] rate_hz = {rate:g} needs a depth sample every {1e6 / rate:.0f} µs but OSR {sen['osr']} "
            f"takes {cycle_us} µs for D1 + D2; lower rate_hz or [sensor] osr")
    tel = data["telemetry"]
    if tel["rate_hz"] > rate:
        raise ProfileError(f"{src}: [telemetry] rate_hz = {tel['rate_hz']:g} is above [loop] rate_hz = {rate:g}")
    if not 0 < tel["link_share"] <= 1:
        raise ProfileError(f"{src}: [telemetry] link_share must be in (0, 1]")
    if not 1 <= tel["system_id"] <= 255:
        raise ProfileError(f"{src}: [telemetry] system_id must be 1..255")
    gcs = tel.get("gcs_system_ids", OPTIONAL_IN[("telemetry", "gcs_system_ids")])
    if tel["system_id"] in gcs:
        raise ProfileError(f"{src}: [telemetry] gcs_system_ids {gcs} contains the vehicle's own system_id "
                           f"{tel['system_id']}; a ground station must have another id (255 is usual)")
    splo, sphi = data["firmware"]["setpoint_range_m"]
    if splo < lo or sphi > hi:
        raise ProfileError(f"{src}: [firmware] setpoint_range_m must lie inside [sensor] depth_range_m {[lo, hi]}")
    if data["firmware"]["pwm_frame_hz"] not in (50, 400):
        raise ProfileError(f"{src}: [firmware] pwm_frame_hz must be 50 or 400")
    bus = {**OPTIONAL_SECTIONS["bus"], **data.get("bus", {})}
    if bus["retries"] > 10:
        raise ProfileError(f"{src}: [bus] retries = {bus['retries']} is more than 10; a transfer that failed "
                           "that often is not transient")
    cal = {**CALIBRATION_DEFAULTS, **data.get("calibration", {})}
    _check_calibration(cal, (lo, hi), src)
    _check_law_owned(data, law_path, mods, src)
    prof = Profile(
        name=data["name"],
        numeric=data["numeric"],
        rate_hz=float(rate),
        length_unit_m=float(data["units"]["length_unit_m"]),
        neutral_us=float(th["neutral_us"]),
        u_l=float(u_l),
        u_r=float(u_r),
        u_cl=float(u_cl),
        u_cr=float(u_cr),
        deadzone_compensation=th["deadzone_compensation"],
        estimator_bandwidth_hz=float(data["estimator"]["bandwidth_hz"]),
        reference_shaping=data["reference"]["shaping"],
        reference_wn=float(data["reference"]["natural_frequency_rad_s"]),
        depth_range_m=(float(lo), float(hi)),
        sensor=dict(sen),
        firmware=dict(data["firmware"]),
        telemetry=_with_defaults("telemetry", data["telemetry"]),
        ardusub={k: float(v) for k, v in data["ardusub"].items()},
        gate={**OPTIONAL_SECTIONS["gate"], **data.get("gate", {})},
        bus={**OPTIONAL_SECTIONS["bus"], **data.get("bus", {})},
        calibration=cal,
        controller=data.get("controller", OPTIONAL["controller"]),
        law_path=law_path,
        base=base,
        ext=ext,
        source=src,
        sha256=canonical_hash(data),
        raw=_deep_copy(data),
    )
    _check_limits(prof, data, src)
    prof = replace(prof, tunable=_check_tunable(tun_raw, prof, src))
    _check_law_sections(prof, law_sections, src)
    return prof


def _law_path(value: Any, base: str, src: str) -> str:
    """The law file a profile names (`law = "my_law.py"`, relative to the profile), resolved; "" for none."""
    if value in ("", None):
        return ""
    if not isinstance(value, str):
        raise ProfileError(f"{src}: law = {value!r} must be a string (the path of a .py law module)")
    p = Path(value)
    if not p.is_absolute():
        p = Path(base or ".") / p
    if p.suffix != ".py" or not p.is_file():
        raise ProfileError(f"{src}: law = {value!r}: no law file there (a .py law module, relative to the profile); "
                           "fix the path")
    return str(p.resolve())


def _law_modules(law_path: str) -> dict:
    """The bundled law modules and the profile's law file (spec -> module); a law file that does not
    import is refused when it is traced, with its own line."""
    from .law.graph import LawError
    from .law.trace import load_module

    mods = {}
    for spec in list(BUNDLED_LAWS) + ([law_path] if law_path else []):
        try:
            mods[spec] = load_module(spec)
        except LawError:
            continue
    return mods


def _check_law_owned(data: dict, law_path: str, mods: dict, src: str) -> None:
    """The sections the law modules own (a module's SECTIONS: its schema, in this module's kinds): each
    one the profile carries is checked against the union of the laws' keys for it; the sections of the
    law the profile flies must be there, in full, and pass its check_profile."""
    from .law.graph import LawError

    own = law_path or data.get("controller", OPTIONAL["controller"])
    union: dict = {}
    for mod in mods.values():
        for sec, keys in (getattr(mod, "SECTIONS", None) or {}).items():
            union.setdefault(sec, {}).update(keys)
    mine = getattr(mods.get(own), "SECTIONS", None) or {}
    for sec, keys in union.items():
        if sec not in data:
            if sec in mine:
                ref = getattr(mods[own], "PROFILE", "paper")
                raise ProfileError(f"{src}: missing key [{sec}]; the law {own!r} needs it; add it "
                                   f"(see codegen/profiles/{ref}.toml)")
            continue
        if not isinstance(data[sec], dict):
            raise ProfileError(f"{src}: [{sec}] must be a table")
        for key in data[sec]:
            if key not in keys:
                raise ProfileError(f"{src}: unknown key [{sec}] {key}; known keys here: {', '.join(sorted(keys))}")
        for key, kind in keys.items():
            if key in data[sec]:
                check_leaf(f"[{sec}] {key}", kind, data[sec][key], src)
            elif key in mine.get(sec, {}):
                raise ProfileError(f"{src}: missing key [{sec}] {key}; add it (see codegen/profiles/"
                                   f"{getattr(mods[own], 'PROFILE', 'paper')}.toml)")
    check = getattr(mods.get(own), "check_profile", None)
    if check is not None:
        try:
            check(data)
        except LawError as e:
            raise ProfileError(f"{src}: {e}") from None


def _law_of(prof: "Profile") -> str:
    """The law module the profile flies: the user's file, or a bundled module."""
    return prof.law_path or prof.controller


def _check_law_sections(prof: "Profile", sections: set, src: str) -> None:
    """Tables the schema does not know must be read by the profile's law (its parameters)."""
    if not sections:
        return
    law = _law_of(prof)
    read: set = set()
    if law is not None:
        from .law.design import graph

        read = graph(prof, law).law.reads
    for sec in sorted(sections):
        for key in prof.raw[sec]:
            if (sec, key) not in read:
                raise ProfileError(f"{src}: unknown key [{sec}] {key}: neither the profile schema nor the law "
                                   f"{law or prof.controller!r} reads it; remove it or fix its name")


def _with_defaults(section: str, table: dict) -> dict:
    """A copy of a profile table with its absent optional keys (OPTIONAL_IN) at their defaults."""
    out = _deep_copy(table)
    for (sec, key), default in OPTIONAL_IN.items():
        if sec == section and key not in out:
            out[key] = _deep_copy(default)
    return out


def _check_calibration(cal: dict, depth_range: tuple[float, float], src: str) -> None:
    """The [calibration] envelope and timing make sense together (codegen/calibration.py plays them)."""
    lo, hi = cal["min_depth_m"], cal["max_depth_m"]
    if not depth_range[0] <= lo < hi <= depth_range[1]:
        raise ProfileError(f"{src}: [calibration] min_depth_m < max_depth_m must lie inside [sensor] depth_range_m "
                           f"{list(depth_range)} (got {lo:g}, {hi:g})")
    if not 2.0 * cal["margin_m"] < hi - lo:
        raise ProfileError(f"{src}: [calibration] margin_m = {cal['margin_m']:g} leaves no room inside the envelope "
                           f"[{lo:g}, {hi:g}] m; use margin_m < {(hi - lo) / 2:g}")
    if not 0.5 <= cal["step_us"] <= 50.0:
        raise ProfileError(f"{src}: [calibration] step_us must be in [0.5, 50] µs (got {cal['step_us']:g})")
    if not 0.5 <= cal["link_timeout_s"] <= 60.0:
        raise ProfileError(f"{src}: [calibration] link_timeout_s must be in [0.5, 60] s")
    if cal["max_duration_s"] > 600.0:
        raise ProfileError(f"{src}: [calibration] max_duration_s must be <= 600 s")
    for k in ("settle_s", "hold_s", "start_hold_s"):
        if cal[k] > 60.0:
            raise ProfileError(f"{src}: [calibration] {k} must be <= 60 s (got {cal[k]:g})")


# physics bounds where a C type would allow nonsense (kg/m^3, Pa): fresh water to dense brine;
# a mountain lake's air pressure to a storm's sea level
# an ESC's neutral pulse (µs) lies in the servo-pulse range
PHYSICS = {("sensor", "fluid_density_kg_m3"): (900, 1300), ("sensor", "surface_pressure_pa"): (30_000, 120_000),
           ("thruster", "neutral_us"): (800, 2200)}
NAME_RE = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"


def _check_limits(prof: "Profile", data: dict, src: str) -> None:
    """Each value against physics and against the C type it lands in (codegen/contract.py SETTINGS)."""
    import re

    from .contract import C_RANGE, SETTINGS

    if not re.fullmatch(NAME_RE, data["name"]):
        raise ProfileError(f"{src}: name {data['name']!r} must be 1-64 letters, digits, '_', '.' or '-' "
                           "(it becomes a C string and a file name)")
    for (sec, key), (lo, hi) in PHYSICS.items():
        v = data[sec][key]
        if not lo <= v <= hi:
            raise ProfileError(f"{src}: [{sec}] {key} = {v} is outside the physical range [{lo}, {hi}]")
    for st in SETTINGS:
        raw = st.value(prof)
        vals = tuple(int(x) for x in raw) if isinstance(raw, tuple) else (int(raw),)
        lo, hi = C_RANGE[st.ctype]
        for v in vals:
            if lo <= v <= hi:
                continue
            raise ProfileError(f"{src}: {st.key} gives {st.name} = {v}, which does not fit the firmware's "
                               f"{st.ctype} [{lo}, {hi}]; use a {'smaller' if v > hi else 'larger'} value")


def resolve(path_or_name: str | Path, directory: Path, kind: str) -> Path:
    """A file path, or the name of a bundled file ("paper" -> profiles/paper.toml)."""
    p = Path(path_or_name)
    if p.suffix != ".toml" and not p.exists():
        cand = directory / f"{p.name}.toml"
        if cand.exists():
            return cand
    if not p.exists():
        names = ", ".join(sorted(x.stem for x in directory.glob("*.toml")))
        raise ProfileError(f"{kind} {str(path_or_name)!r} not found; give a path or one of: {names}")
    return p


def read_toml(path: Path, kind: str) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{kind} {path.name}: not valid TOML ({exc}); fix the syntax") from None
    except UnicodeDecodeError as exc:
        raise ProfileError(f"{kind} {path.name}: not UTF-8 text (byte {exc.start}); save it as UTF-8 TOML") from None
    except OSError as exc:
        raise ProfileError(f"{kind} {path}: cannot read ({exc.strerror})") from None


def load_profile(path_or_name: str | Path = "paper") -> Profile:
    """Load and validate a controller profile by path or bundled name."""
    path = resolve(path_or_name, PROFILE_DIR, "profile")
    return profile_from_dict(read_toml(path, "profile"), src=path.name, base=str(path.resolve().parent))


def load_profile_ref(ref: str) -> Profile:
    """A profile as the sweep names it to its workers: "NAME_OR_PATH", or "NAME_OR_PATH|law=LAW_PATH"
    (the profile flying a law file of the user's, `--law`)."""
    base, sep, law = str(ref).partition("|law=")
    prof = load_profile(base)
    return prof.with_changes(law=law) if sep else prof
