"""The contract: every fact that the Python side and the C side must agree on, declared once.

docs/architecture.md lists each fact and its one home.  The homes are:

- here, for what the generator writes into C: the fields every law's state has
  (`COMMON_STATE_FIELDS`; the rest of ``abc_state_t`` comes from the law's trace, codegen/law),
  the telemetry layout per law (`TELEMETRY_BY_LAW`: each law module's array, laid out around the
  application's values of ABCSTATE), and the firmware
  settings that come from the profile (`SETTINGS`, rendered into ``abc_app_config.h``,
  which the application, the host port and the board layer all include);
- the C headers, for what hand-written C defines and Python only reads: the host port's
  accessor ids (``enum host_get_id`` in firmware_stm32/host/hal_host.h, read through cffi
  from the compiled enum) and the MS5837 conversion times (firmware_stm32/app/ms5837.h,
  the datasheet's table, parsed by `ms5837_timing`).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

from .resources import firmware_dir

# ---------------------------------------------------------------------------------------------
# Controller state (abc_state_t): each law's struct comes from its trace (codegen/law/emit.py
# struct_fields); these fields every law has: the application, the host port and the telemetry
# read only these directly
# ---------------------------------------------------------------------------------------------
COMMON_STATE_FIELDS = ("started", "sat_events", "input_clamps", "zm", "zd", "pwm")


# ---------------------------------------------------------------------------------------------
# Telemetry: DEBUG_FLOAT_ARRAY "ABCSTATE" data[] layout (index = position)
# ---------------------------------------------------------------------------------------------
ABCSTATE_NAME = "ABCSTATE"
ABCSTATE_ARRAY_ID = 1
ABCSTATE = ("depth_m", "setpoint_m", "error_m", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us",
            "fault_flags", "sat_events", "mode", "pwm_us", "armed")

@dataclass(frozen=True)
class StateArray:
    """A DEBUG_FLOAT_ARRAY telemetry layout: its name (char[10] on the wire), array id and values."""

    name: str
    array_id: int
    fields: tuple[str, ...]


#: the telemetry layout of each controller law
#: values the application fills whatever the law (telemetry.c); the rest are the law's
#: (`abc_telemetry_fill` in the generated abc_law.h)
TELEMETRY_APP_FIELDS = ("depth_m", "setpoint_m", "error_m", "u_us", "fault_flags", "sat_events", "mode", "pwm_us",
                        "armed")


def _law_arrays() -> dict:
    """The bundled law modules' arrays (their TELEMETRY, laid out around the application's values)."""
    from .law.design import telemetry_layout
    from .laws import BUNDLED

    out = {}
    for law in BUNDLED:
        name, aid, names = telemetry_layout(law, ABCSTATE, TELEMETRY_APP_FIELDS)
        out[law] = StateArray(name, aid, names)
    return out


TELEMETRY_BY_LAW = _law_arrays()
assert all(set(a.fields) >= set(TELEMETRY_APP_FIELDS) for a in TELEMETRY_BY_LAW.values())
assert len({a.name for a in TELEMETRY_BY_LAW.values()}) == len({a.array_id for a in TELEMETRY_BY_LAW.values()}) \
    == len(TELEMETRY_BY_LAW)


def telemetry_for(law: str) -> StateArray:
    """The DEBUG_FLOAT_ARRAY layout of controller law `law` (a name, or a law file's path)."""
    if law in TELEMETRY_BY_LAW:
        return TELEMETRY_BY_LAW[law]
    from .law.design import telemetry_layout

    return StateArray(*telemetry_layout(law, ABCSTATE, TELEMETRY_APP_FIELDS))


def law_of_array(name: str) -> str | None:
    """The law whose state array is called `name` ("ABCSTATE" -> "abc"), or None."""
    return next((law for law, a in TELEMETRY_BY_LAW.items() if a.name == name), None)


# ---------------------------------------------------------------------------------------------
# Firmware settings from the profile -> abc_app_config.h (APP_*), each with its C type's range
# ---------------------------------------------------------------------------------------------
OSRS = (256, 512, 1024, 2048, 4096, 8192)
C_RANGE = {"uint16_t": (0, 2**16 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
           "int": (-2**15, 2**15 - 1)}


@dataclass(frozen=True)
class Setting:
    """One APP_* constant: its C type, its value from the profile, and what it is."""

    name: str
    ctype: str
    value: Callable[..., int]
    doc: str
    key: str = ""   # the profile key(s) it comes from, for error lines

    def literal(self, v) -> str:
        if isinstance(v, tuple):   # an array setting: a brace initializer of its elements
            return "{" + ", ".join(self.literal(x) for x in v) + "}"
        if self.ctype == "int":
            return str(v)
        if self.ctype == "int32_t":
            return f"({v})" if v < 0 else str(v)
        return f"{v}u"


def _us(x: float) -> int:
    return int(round(x * 1e6))


def _neutral(p) -> int:
    return int(round(p.neutral_us))


SETTINGS = (
    Setting("APP_PERIOD_US", "uint32_t", lambda p: int(round(1e6 / p.rate_hz)), "control period", key="[loop] rate_hz"),
    Setting("APP_PWM_NEUTRAL_US", "uint16_t", _neutral, "ESC stop: boot, arming and failsafe output", key="[thruster] neutral_us"),
    Setting("APP_PWM_MIN_US", "uint16_t", lambda p: _neutral(p) + math.ceil(p.u_cl), "neutral + ceil(u_cl)", key="[thruster] neutral_us + saturation_us"),
    Setting("APP_PWM_MAX_US", "uint16_t", lambda p: _neutral(p) + math.floor(p.u_cr), "neutral + floor(u_cr)", key="[thruster] neutral_us + saturation_us"),
    Setting("APP_PWM_FRAME_HZ", "uint32_t", lambda p: p.firmware["pwm_frame_hz"], "ESC frame rate", key="[firmware] pwm_frame_hz"),
    Setting("APP_UART_BAUD", "uint32_t", lambda p: p.telemetry["baud"], "telemetry UART, 8N1", key="[telemetry] baud"),
    Setting("APP_SENSOR_VARIANT", "int", lambda p: 0 if p.sensor["model"] == "30BA" else 1,
            "MS5837_30BA = 0, MS5837_02BA = 1", key="[sensor] model"),
    Setting("APP_SENSOR_OSR", "int", lambda p: OSRS.index(p.sensor["osr"]), "ms5837_osr_t index", key="[sensor] osr"),
    Setting("APP_SENSOR_CYCLE_US", "uint32_t", lambda p: sensor_cycle_us(p.sensor["osr"]),
            "D1 + D2 with the driver's margin (ms5837.h)", key="[sensor] osr"),
    Setting("APP_FLUID_DENSITY", "uint16_t", lambda p: p.sensor["fluid_density_kg_m3"], "kg/m^3", key="[sensor] fluid_density_kg_m3"),
    Setting("APP_SURFACE_PA", "int32_t", lambda p: p.sensor["surface_pressure_pa"], "Pa at depth 0", key="[sensor] surface_pressure_pa"),
    Setting("APP_ARMING_US", "uint32_t", lambda p: _us(p.firmware["arming_s"]), "neutral after boot before control", key="[firmware] arming_s"),
    Setting("APP_SAMPLE_TIMEOUT_US", "uint32_t",
            lambda p: int(round(1e6 / p.rate_hz)) * p.firmware["sample_timeout_periods"],
            "no new sample for this long = fault", key="[firmware] sample_timeout_periods"),
    Setting("APP_DEPTH_MIN_UM", "int32_t", lambda p: _us(p.depth_range_m[0]) - 1_000_000,
            "a reading below this is impossible = fault", key="[sensor] depth_range_m"),
    Setting("APP_DEPTH_MAX_UM", "int32_t", lambda p: _us(p.depth_range_m[1]) + 1_000_000,
            "a reading above this is impossible = fault", key="[sensor] depth_range_m"),
    Setting("APP_SETPOINT_UM", "int32_t", lambda p: _us(max(p.depth_range_m[0], 0.0)), "initial set-point", key="[sensor] depth_range_m"),
    Setting("APP_SETPOINT_MIN_UM", "int32_t", lambda p: _us(p.firmware["setpoint_range_m"][0]),
            "uplink set-points below this are refused", key="[firmware] setpoint_range_m"),
    Setting("APP_SETPOINT_MAX_UM", "int32_t", lambda p: _us(p.firmware["setpoint_range_m"][1]),
            "uplink set-points above this are refused", key="[firmware] setpoint_range_m"),
    Setting("APP_START_ARMED", "int", lambda p: 1 if p.firmware["start_armed"] else 0,
            "1: control after arming without an arm command", key="[firmware] start_armed"),
    Setting("APP_TELEM_PERIOD_US", "uint32_t", lambda p: int(round(1e6 / p.telemetry["rate_hz"])),
            "telemetry frames; HEARTBEAT at 1 Hz", key="[telemetry] rate_hz"),
    Setting("APP_MAV_SYSID", "uint16_t", lambda p: p.telemetry["system_id"], "MAVLink system id (component 1)", key="[telemetry] system_id"),
    Setting("APP_GCS_SYSID_N", "int", lambda p: len(p.telemetry["gcs_system_ids"]),
            "how many ground-station system ids the uplink takes commands from", key="[telemetry] gcs_system_ids"),
    Setting("APP_GCS_SYSIDS", "uint16_t", lambda p: tuple(p.telemetry["gcs_system_ids"]),
            "their ids (an initializer for a uint8_t array)", key="[telemetry] gcs_system_ids"),
    Setting("APP_GATE_MAX_SPEED_UM_S", "uint32_t", lambda p: _us(p.gate["max_speed_m_s"]),
            "sample gate: the fastest real vertical speed, um/s", key="[gate] max_speed_m_s"),
    Setting("APP_GATE_MAX_ACCEL_UM_S2", "uint32_t", lambda p: _us(p.gate["max_accel_m_s2"]),
            "sample gate: the largest real vertical acceleration, um/s^2", key="[gate] max_accel_m_s2"),
    Setting("APP_GATE_NOISE_UM", "uint32_t", lambda p: _us(p.gate["noise_m"]),
            "sample gate: depth noise, one standard deviation, um", key="[gate] noise_m"),
    Setting("APP_GATE_MAX_REJECTS", "uint16_t", lambda p: p.gate["max_rejects"],
            "consecutive rejected samples = sensor fault", key="[gate] max_rejects"),
    Setting("APP_BUS_RETRIES", "uint16_t", lambda p: p.bus["retries"],
            "a failed sensor transfer is tried again on this many next passes", key="[bus] retries"),
    Setting("APP_BUS_FAIL_PERIODS", "uint16_t", lambda p: p.bus["fail_periods"],
            "control periods in a row without a sample for bus errors = fault", key="[bus] fail_periods"),
)
#: bumped when the set or meaning of SETTINGS changes; the board code refuses another layout
SETTINGS_LAYOUT = 3


def _values(v) -> tuple:
    """A setting's value(s) as a tuple of ints (an array setting has several)."""
    return tuple(int(x) for x in v) if isinstance(v, tuple) else (int(v),)


def settings_values(profile) -> list[tuple[Setting, int]]:
    """Each setting with its value for `profile`; ValueError naming the setting if it does not fit its C type."""
    out = []
    for s in SETTINGS:
        raw = s.value(profile)
        v = _values(raw) if isinstance(raw, tuple) else int(raw)
        lo, hi = C_RANGE[s.ctype]
        if not all(lo <= x <= hi for x in _values(v)):
            raise ValueError(f"{s.name} = {v} does not fit {s.ctype} [{lo}, {hi}]")
        out.append((s, v))
    return out


# ---------------------------------------------------------------------------------------------
# Parameters (MAVLink PARAM_*): the firmware's runtime values a ground station reads and sets ->
# abc_app_config.h (APP_PARAM_*); firmware_stm32/app/params.c serves them, stores them in flash
# and applies them; the controller's tunable gains follow them at index APP_PARAM_N + i
# (the generated abc_tunables[], docs/telemetry.md "Parameters")
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    """One parameter: its MAVLink id, its value and range in the unit of its name, the profile key its
    default comes from, and the runtime field (params.c app_rt_t) it sets: field = round(value * scale),
    or, conv "period_us", field = round(1e6 / value)."""

    name: str                       # MAVLink param_id, at most 16 characters
    default: Callable[..., float]   # from the profile
    lo: Callable[..., float]
    hi: Callable[..., float]
    key: str
    field: str
    ctype: str
    scale: float = 1.0
    conv: str = "scale"             # "scale" or "period_us"
    whole: bool = False             # only whole numbers (a float on the wire, MAV_PARAM_TYPE_REAL32)
    effect: str = "at once"         # or "at the next boot"
    doc: str = ""
    setting: str = ""               # the APP_* setting whose value the default must give (checked by tests)
    ptype: str = "real32"           # MAV_PARAM_TYPE_REAL32: every parameter is a float on the wire

    def default_in(self, profile) -> float:
        return float(self.default(profile))

    def range_in(self, profile) -> tuple[float, float]:
        """[lo, hi] for `profile`, widened to hold the profile's own value."""
        d = self.default_in(profile)
        return min(float(self.lo(profile)), d), max(float(self.hi(profile)), d)


def _rate_max(p) -> float:
    from .telemetry import rate_max

    return rate_max(p)


PARAMS = (
    Param("SP_MIN_M", lambda p: p.firmware["setpoint_range_m"][0], lambda p: p.depth_range_m[0],
          lambda p: p.depth_range_m[1], "[firmware] setpoint_range_m", "setpoint_min_um", "int32_t", 1e6,
          doc="uplink set-points below this are refused (m, down positive); at most SP_MAX_M",
          setting="APP_SETPOINT_MIN_UM"),
    Param("SP_MAX_M", lambda p: p.firmware["setpoint_range_m"][1], lambda p: p.depth_range_m[0],
          lambda p: p.depth_range_m[1], "[firmware] setpoint_range_m", "setpoint_max_um", "int32_t", 1e6,
          doc="uplink set-points above this are refused (m); at least SP_MIN_M", setting="APP_SETPOINT_MAX_UM"),
    Param("ARMING_S", lambda p: p.firmware["arming_s"], lambda p: 0.0, lambda p: 30.0, "[firmware] arming_s",
          "arming_us", "uint32_t", 1e6, effect="at the next boot",
          doc="neutral after boot before control (the ESC's arming time), s", setting="APP_ARMING_US"),
    Param("TELEM_RATE_HZ", lambda p: p.telemetry["rate_hz"], lambda p: 0.1, _rate_max, "[telemetry] rate_hz",
          "telem_period_us", "uint32_t", conv="period_us",
          doc="controller-state frames per second (pressure and PWM at half of it); at most what the link "
              "budget allows (codegen/telemetry.py rate_max)", setting="APP_TELEM_PERIOD_US"),
    Param("SYSID_MYGCS", lambda p: p.telemetry["gcs_system_ids"][0], lambda p: 1.0, lambda p: 255.0,
          "[telemetry] gcs_system_ids", "gcs_sysid", "uint16_t", whole=True,
          doc="the ground station's system id (the first of the profile's list; the others stay); not the "
              "vehicle's own"),
    Param("GATE_SPEED_MAX", lambda p: p.gate["max_speed_m_s"], lambda p: 0.05, lambda p: 10.0,
          "[gate] max_speed_m_s", "gate_max_speed_um_s", "uint32_t", 1e6,
          doc="sample gate: the fastest real vertical speed, m/s", setting="APP_GATE_MAX_SPEED_UM_S"),
    Param("GATE_ACCEL_MAX", lambda p: p.gate["max_accel_m_s2"], lambda p: 0.05, lambda p: 50.0,
          "[gate] max_accel_m_s2", "gate_max_accel_um_s2", "uint32_t", 1e6,
          doc="sample gate: the largest real vertical acceleration, m/s^2", setting="APP_GATE_MAX_ACCEL_UM_S2"),
    Param("GATE_NOISE_M", lambda p: p.gate["noise_m"], lambda p: 0.0001, lambda p: 0.1, "[gate] noise_m",
          "gate_noise_um", "uint32_t", 1e6, doc="sample gate: depth noise, one standard deviation, m",
          setting="APP_GATE_NOISE_UM"),
    Param("GATE_REJECT_MAX", lambda p: p.gate["max_rejects"], lambda p: 1.0, lambda p: 100.0, "[gate] max_rejects",
          "gate_max_rejects", "uint16_t", whole=True, doc="consecutive rejected samples = sensor fault",
          setting="APP_GATE_MAX_REJECTS"),
)
assert all(len(q.name) <= 16 for q in PARAMS) and len({q.name for q in PARAMS}) == len(PARAMS)
#: pairs (a, b) of parameters with a <= b (a PARAM_SET that would break it is refused)
PARAM_ORDER = (("SP_MIN_M", "SP_MAX_M"),)


def n_tunables(profile) -> int:
    """The number of tunable gains of the profile's controller (its [tunable] table; 0 without one)."""
    t = getattr(profile, "tunable", None)
    return len(t) if t else 0


def _c_float(x: float) -> str:
    import numpy as np

    r = repr(float(np.float32(x)))   # the float the C table holds (a value below float's range is 0)
    return (r if ("e" in r or "." in r) else r + ".0") + "f"


def params_layout() -> int:
    """A 16-bit id of the parameter set (names, types and order): a stored set of another layout is not loaded."""
    import hashlib

    h = hashlib.sha256("|".join(f"{q.name}:{q.ptype}" for q in PARAMS).encode()).digest()
    return int.from_bytes(h[:2], "little")


def params_values(profile) -> list[dict]:
    """Each parameter with its default and range for `profile`, as the C table renders them."""
    out = []
    for i, q in enumerate(PARAMS):
        lo, hi = q.range_in(profile)
        out.append(dict(param=q, index=i, default=q.default_in(profile), lo=lo, hi=hi,
                        c_default=_c_float(q.default_in(profile)), c_lo=_c_float(lo), c_hi=_c_float(hi),
                        c_scale=_c_float(q.scale)))
    return out


# ---------------------------------------------------------------------------------------------
# MS5837 timing: the datasheet table lives in firmware_stm32/app/ms5837.h; read it from there
# ---------------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def ms5837_timing() -> tuple[dict[int, int], int]:
    """({osr: max conversion time µs}, driver margin µs) as ms5837.h defines them."""
    text = (firmware_dir() / "app" / "ms5837.h").read_text()
    conv = {int(osr): int(us) for osr, us in re.findall(r"#define\s+MS5837_CONV_US_OSR(\d+)\s+(\d+)u", text)}
    m = re.search(r"#define\s+MS5837_CONV_MARGIN_US\s+(\d+)u", text)
    if sorted(conv) != list(OSRS) or m is None:
        raise RuntimeError("ms5837.h: MS5837_CONV_US_OSR* or MS5837_CONV_MARGIN_US not found")
    return conv, int(m.group(1))


def sensor_cycle_us(osr: int) -> int:
    """One D1 + D2 cycle as the driver runs it: 2 * (conversion time + margin), µs."""
    conv, margin = ms5837_timing()
    return 2 * (conv[osr] + margin)


# ---------------------------------------------------------------------------------------------
# Host port accessors: enum host_get_id in hal_host.h
# ---------------------------------------------------------------------------------------------
def host_enum_cdef(enum: str, header: str = "host/hal_host.h") -> str:
    """The cffi declaration of `enum <enum>` from a firmware header (hal_host.h unless told), values
    left to the C compiler ("...")."""
    text = (firmware_dir() / header).read_text()
    m = re.search(r"enum\s+" + enum + r"\s*\{([^}]*)\}", text)
    if m is None:
        raise RuntimeError(f"{header}: enum {enum} not found")
    names = [n.split("=")[0].strip() for n in m.group(1).split(",") if n.strip()]
    return f"enum {enum} {{ {', '.join(names)}, ... }};"


# ---------------------------------------------------------------------------------------------
# The firmware's target flags: firmware_stm32/Makefile (ARCH, CFLAGS) is their home; the PIL
# and the tests that cross-compile read them from there
# ---------------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def firmware_flags() -> dict[str, list[str]]:
    """{"arch": [...], "cflags": [...]} as firmware_stm32/Makefile sets ARCH and CFLAGS (CFLAGS
    without the dependency-file and call-graph flags and EXTRA_CFLAGS)."""
    text = (firmware_dir() / "Makefile").read_text().replace("\\\n", " ")
    var = {}
    for name in ("ARCH", "CFLAGS"):
        m = re.search(rf"^{name}\s*:=\s*(.*)$", text, re.M)
        if m is None:
            raise RuntimeError(f"firmware_stm32/Makefile: {name} not found")
        var[name] = m.group(1).split()
    cflags = []
    for w in var["CFLAGS"]:
        if w == "$(ARCH)":
            cflags += var["ARCH"]
        elif w not in ("-MMD", "-MP", "-fcallgraph-info=su", "$(EXTRA_CFLAGS)"):
            if "$(" in w:
                raise RuntimeError(f"firmware_stm32/Makefile: CFLAGS has {w}, which firmware_flags cannot expand")
            cflags.append(w)
    return {"arch": var["ARCH"], "cflags": cflags}
