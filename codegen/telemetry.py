"""Telemetry at build time: the MAVLink C library from pymavlink's mavgen, and the link budget.

The C library is generated from the message definitions pymavlink ships (common set,
MAVLink 2) into a build directory; nothing of it is committed.  The link budget refuses a
telemetry set whose bytes per second exceed `[telemetry] link_share` of the radio's UART
(`baud`, 8N1 = 10 bits per byte), or what the radio itself carries over the air
(`[telemetry] radio_bytes_per_s`, sustained; 300 B/s when absent: the YL-100 estimate of
docs/sources.md). The radio is the tighter limit at 9600 baud: bytes the UART delivers faster
than the air rate are lost inside the radio, where the firmware cannot count them. The budget
works from frame sizes held here as data, so generating the controller's C needs pymavlink only
when the MAVLink C library is built.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from .profile import Profile, ProfileError

# what the vehicle sends per telemetry period, and per second, and the ABCSTATE layout
from .contract import ABCSTATE as ABCSTATE_FIELDS  # noqa: E402  (the layout's home: codegen/contract.py)
from .contract import ABCSTATE_ARRAY_ID, ABCSTATE_NAME  # noqa: E402

#: STATUSTEXT budget, per second: the firmware sends at most one a second and, on average, at most
#: one every 1 / STATUSTEXT_PER_S s (a bucket of TEXT_BURST texts refilled at this rate; telemetry.c)
STATUSTEXT_PER_S = 0.25
TEXT_BURST = 4
#: SCALED_PRESSURE and SERVO_OUTPUT_RAW go every DETAIL_DIV-th telemetry period (ABCSTATE every one)
DETAIL_DIV = 2
#: the periodic streams, as (per second whatever the telemetry rate, per second per Hz of telemetry rate):
#: HEARTBEAT, SYS_STATUS and VFR_HUD at 1 Hz (what a ground station shows), the controller's state array
#: at the telemetry rate (`[telemetry] rate_hz`, parameter TELEM_RATE_HZ), the detailed raw values at
#: half of it (ArduPilot's stream groups work the same way: each group has its own rate)
STREAMS = {"HEARTBEAT": (1.0, 0.0), "SYS_STATUS": (1.0, 0.0), "VFR_HUD": (1.0, 0.0),
           "DEBUG_FLOAT_ARRAY": (0.0, 1.0), "SCALED_PRESSURE": (0.0, 1.0 / DETAIL_DIV),
           "SERVO_OUTPUT_RAW": (0.0, 1.0 / DETAIL_DIV), "STATUSTEXT": (STATUSTEXT_PER_S, 0.0)}
#: the steady set may use at most this share of the link (the tighter of the UART's share and the radio)
STEADY_MAX_SHARE = 0.8
#: every parameter must download in at most this long, in what the steady set leaves of the link
PARAM_DOWNLOAD_MAX_S = 10.0


def common_xml() -> Path:
    import pymavlink

    p = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"
    if not p.exists():
        raise ProfileError("pymavlink's common.xml not found; reinstall pymavlink (pip install pymavlink)")
    return p


def generate_mavlink(out_dir: Path) -> Path:
    """Run mavgen (C, wire protocol 2.0) into out_dir once per pymavlink version; return the include dir.

    Processes that share out_dir (parallel tests, the firmware build) take turns on a lock in it, so
    none reads a header another one is still writing."""
    import fcntl

    import pymavlink

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        stamp = out_dir / ".pymavlink-version"
        version = getattr(pymavlink, "__version__", "unknown")
        if (out_dir / "common" / "mavlink.h").exists() and stamp.exists() and stamp.read_text() == version:
            write_rx_table(out_dir)
            return out_dir
        r = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=C", "--wire-protocol=2.0",
                            f"--output={out_dir}", str(common_xml())], capture_output=True, text=True)
        if r.returncode != 0 or not (out_dir / "common" / "mavlink.h").exists():
            raise ProfileError(f"mavgen failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
        stamp.write_text(version)
        write_rx_table(out_dir)
    return out_dir


# The messages the vehicle parses (firmware_stm32/app/abc_mavlink.h includes only their CRC entries:
# the full table of common.xml is 2.5 KB of flash).  A frame of any other id fails its checksum in
# the parser and is dropped, as the firmware would ignore it anyway.  tests/vboard/test_memory.py
# checks that every message the application's sources decode or compare a msgid with is here.
RECEIVED = ("HEARTBEAT", "SET_MODE", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET",
            "MISSION_REQUEST_LIST", "MISSION_ACK", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT",
            "COMMAND_LONG", "TIMESYNC", "PING", "SYSTEM_TIME", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL")
RX_TABLE = "abc_mavlink_rx.h"
_ENTRY = re.compile(r"\{(\d+), (\d+), (\d+), (\d+), (\d+), (\d+), (\d+)\}")


def rx_entries(mavlink_dir: Path) -> list[tuple[int, ...]]:
    """The CRC-table entries of RECEIVED, from the generated library's common.h (sorted by id)."""
    from pymavlink.dialects.v20 import common as dialect

    text = (Path(mavlink_dir) / "common" / "common.h").read_text()
    m = re.search(r"#define MAVLINK_MESSAGE_CRCS \{(.*)\}\s*$", text, re.M)
    if m is None:
        raise ProfileError("MAVLINK_MESSAGE_CRCS not found in the generated common.h; regenerate the MAVLink library")
    table = {int(e[0]): tuple(int(x) for x in e) for e in _ENTRY.findall(m.group(1))}
    ids = sorted(getattr(dialect, f"MAVLINK_MSG_ID_{name}") for name in RECEIVED)
    return [table[i] for i in ids]


def write_rx_table(mavlink_dir: Path) -> Path:
    """Write abc_mavlink_rx.h (MAVLINK_MESSAGE_CRCS of RECEIVED) into the library's directory, if it changed."""
    rows = ", ".join("{%s}" % ", ".join(str(x) for x in e) for e in rx_entries(mavlink_dir))
    text = ("/* Generated by codegen/telemetry.py (RECEIVED): the CRC entries of the messages the vehicle parses. */\n"
            "#ifndef ABC_MAVLINK_RX_H\n#define ABC_MAVLINK_RX_H\n"
            f"#define MAVLINK_MESSAGE_CRCS {{{rows}}}\n#endif\n")
    path = Path(mavlink_dir) / RX_TABLE
    if not path.exists() or path.read_text() != text:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


# MAVLink 2, unsigned: header 10 bytes (magic, len, incompat and compat flags, seq, sysid, compid,
# 3-byte msgid) + 2 checksum bytes around the payload.
MAVLINK2_OVERHEAD = 12
# a signed frame (make firmware SIGNING_KEY=...) carries 13 more: link id, 6-byte timestamp, 6-byte signature
MAVLINK2_SIGNATURE = 13
# Payload bytes of each message the vehicle sends, all its fields non-zero (MAVLink 2 drops trailing
# zero bytes, so fields the vehicle leaves 0 at the end cost nothing), from common.xml's field types
# in wire order (largest type first, extensions last).  Data, so that the link budget (and so the
# controller's code generation) needs no pymavlink; tests check them against pymavlink's packing.
PAYLOAD_BYTES = {
    "HEARTBEAT": 9,            # custom_mode u32; type, autopilot, base_mode, system_status, mavlink_version u8
    "SCALED_PRESSURE": 16,     # time_boot_ms u32, press_abs f32, press_diff f32, temperature i16,
                               # temperature_press_diff i16 (extension)
    "SERVO_OUTPUT_RAW": 21,    # time_usec u32, servo1..8_raw u16, port u8 (extensions servo9..16 left 0)
    "DEBUG_FLOAT_ARRAY": 20 + 4 * len(ABCSTATE_FIELDS),   # time_usec u64, array_id u16, name char[10];
                               # data f32[58] (extension) up to the last ABCSTATE field
    "STATUSTEXT": 51,          # severity u8, text char[50] (extensions id, chunk_seq left 0)
    "SYS_STATUS": 31,          # sensors present/enabled/health u32 x3, load, voltage u16, current i16,
                               # drop_rate, errors_comm, errors_count1..4 u16, battery_remaining i8
                               # (extensions *_extended left 0)
    "VFR_HUD": 20,             # airspeed, groundspeed, alt, climb f32, heading i16, throttle u16
    "PARAM_VALUE": 25,         # param_value f32, param_count, param_index u16, param_id char[16], param_type u8
}
#: what the vehicle sends only when asked (not in the steady budget): their worst-case payloads
ON_REQUEST_PAYLOAD_BYTES = {"AUTOPILOT_VERSION": 78, "PROTOCOL_VERSION": 22, "COMMAND_ACK": 10,
                            "MISSION_COUNT": 9, "TIMESYNC": 18, "PING": 14}


def frame_sizes(signed: bool = False) -> dict[str, int]:
    """Worst-case MAVLink 2 frame size of each message the vehicle sends (all fields non-zero)."""
    extra = MAVLINK2_SIGNATURE if signed else 0
    return {k: MAVLINK2_OVERHEAD + extra + n for k, n in PAYLOAD_BYTES.items()}


def frame_sizes_pymavlink() -> dict[str, int]:
    """frame_sizes() measured: each message packed by pymavlink with every field the vehicle fills non-zero."""
    from pymavlink.dialects.v20 import common as m

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = {
        "HEARTBEAT": m.MAVLink_heartbeat_message(12, 0, 255, 0xFFFFFFFF, 255, 3),
        "SCALED_PRESSURE": m.MAVLink_scaled_pressure_message(2**31, 1.0, 1.0, -1, -1),
        "SERVO_OUTPUT_RAW": m.MAVLink_servo_output_raw_message(2**31, 1, *([1500] * 8)),
        "DEBUG_FLOAT_ARRAY": m.MAVLink_debug_float_array_message(2**63, ABCSTATE_NAME.encode(), ABCSTATE_ARRAY_ID,
                                                                 [1.0] * len(ABCSTATE_FIELDS) + [0.0] * (58 - len(ABCSTATE_FIELDS))),
        "STATUSTEXT": m.MAVLink_statustext_message(3, b"x" * 50),
        "SYS_STATUS": m.MAVLink_sys_status_message(1, 1, 1, 1, 1, -1, -1, 1, 1, 1, 1, 1, 1),
        "VFR_HUD": m.MAVLink_vfr_hud_message(airspeed=1.0, groundspeed=1.0, heading=1, throttle=257, alt=1.0, climb=1.0),
        "PARAM_VALUE": m.MAVLink_param_value_message(param_id=b"X" * 16, param_value=1.0, param_type=9, param_count=20, param_index=19),
    }
    return {k: len(v.pack(mav)) for k, v in msgs.items()}


def record_frame_bytes(per_frame: int, signed: bool = False) -> int:
    """Worst-case size of one CALREC frame with `per_frame` samples (codegen/calibration.py's layout)."""
    from .calibration import RECORD_HEADER

    return MAVLINK2_OVERHEAD + (MAVLINK2_SIGNATURE if signed else 0) + 20 + 4 * (len(RECORD_HEADER) + per_frame)


def _record_layout(profile: Profile, decim: int) -> dict:
    """The calibration record with one sample per `decim` control periods: samples per frame (one frame
    per telemetry period, at most RECORD_MAX_PER_FRAME samples) and frames per second."""
    from .calibration import RECORD_MAX_PER_FRAME

    rate = profile.rate_hz / decim
    per_frame = max(1, min(RECORD_MAX_PER_FRAME, int(round(rate / profile.telemetry["rate_hz"]))))
    return {"decim": decim, "sample_rate_hz": rate, "per_frame": per_frame, "frames_per_s": rate / per_frame}


def calibration_record(profile: Profile) -> dict:
    """The record's layout: the smallest decimation (1 = one sample per control period) whose
    calibrating telemetry set fits the UART's share and the radio; ProfileError if none up to
    RECORD_MAX_DECIM does."""
    from .calibration import RECORD_MAX_DECIM

    for decim in range(1, RECORD_MAX_DECIM + 1):
        lay = _record_layout(profile, decim)
        b = budget(profile, calibrating=lay)
        if b["total_bytes_per_s"] <= min(b["allowed_bytes_per_s"], b["radio_bytes_per_s"]):
            return lay
    raise ProfileError(
        f"{profile.source}: the calibration record does not fit the link even at one sample per {RECORD_MAX_DECIM} "
        f"control periods; raise [telemetry] radio_bytes_per_s (a faster radio) or lower [telemetry] rate_hz")


def link_limit(profile: Profile) -> float:
    """Bytes per second the link carries: the tighter of `link_share` of the UART and the radio's air rate."""
    t = profile.telemetry
    return min(t["baud"] / 10.0 * t["link_share"], float(t["radio_bytes_per_s"]))


def n_params(profile: Profile) -> int:
    """How many parameters the firmware of `profile` has (codegen/contract.py PARAMS + the law's tunable gains)."""
    from .contract import PARAMS, n_tunables

    return len(PARAMS) + n_tunables(profile)


def steady_coefficients(signed: bool = False) -> tuple[float, float]:
    """(B/s whatever the telemetry rate, B/s per Hz of telemetry rate) of the periodic streams."""
    sizes = frame_sizes(signed)
    fixed = sum(sizes[k] * a for k, (a, _) in STREAMS.items())
    per_hz = sum(sizes[k] * b for k, (_, b) in STREAMS.items())
    return fixed, per_hz


def budget(profile: Profile, signed: bool = False, rate_hz: float | None = None,
           calibrating: dict | bool = False) -> dict:
    """Bytes per second of the periodic set against the link (`signed`: every frame signed), and the time a
    whole parameter download takes in what the set leaves of the link.

    `calibrating` (True, or a layout from calibration_record): the set during a calibration, where
    the calibration record (DEBUG_FLOAT_ARRAY "CALREC") replaces the controller's state array."""
    t = profile.telemetry
    rate = float(t["rate_hz"] if rate_hz is None else rate_hz)
    sizes = frame_sizes(signed)
    rows = {k: {"bytes": sizes[k], "per_s": a + b * rate, "bytes_per_s": sizes[k] * (a + b * rate)}
            for k, (a, b) in STREAMS.items()}
    if calibrating:
        lay = calibrating if isinstance(calibrating, dict) else calibration_record(profile)
        del rows["DEBUG_FLOAT_ARRAY"]
        n = record_frame_bytes(lay["per_frame"], signed)
        rows["CALREC"] = {"bytes": n, "per_s": lay["frames_per_s"], "bytes_per_s": n * lay["frames_per_s"]}
    total = sum(r["bytes_per_s"] for r in rows.values())
    link = t["baud"] / 10.0
    radio = float(t["radio_bytes_per_s"])
    limit = link_limit(profile)
    n = n_params(profile)
    left = limit - total
    dl_bytes = n * sizes["PARAM_VALUE"]
    return {"messages": rows, "rate_hz": rate, "total_bytes_per_s": total, "link_bytes_per_s": link,
            "allowed_bytes_per_s": link * t["link_share"], "share_used": total / link,
            "radio_bytes_per_s": radio, "radio_share_used": total / radio,
            "limit_bytes_per_s": limit, "limit_share_used": total / limit, "steady_max_share": STEADY_MAX_SHARE,
            "params": n, "param_frame_bytes": sizes["PARAM_VALUE"], "param_download_bytes": dl_bytes,
            "param_bytes_per_s": left, "param_download_s": dl_bytes / left if left > 0 else float("inf")}


def rate_max(profile: Profile, signed: bool = False) -> float:
    """The highest telemetry rate (Hz, 2 decimals, at most the control rate) at which the steady set stays
    within STEADY_MAX_SHARE of the link and every parameter downloads in PARAM_DOWNLOAD_MAX_S."""
    fixed, per_hz = steady_coefficients(signed)
    limit = link_limit(profile)
    dl = n_params(profile) * frame_sizes(signed)["PARAM_VALUE"]
    r = min((STEADY_MAX_SHARE * limit - fixed) / per_hz, (limit - dl / PARAM_DOWNLOAD_MAX_S - fixed) / per_hz)
    return min(float(profile.rate_hz), max(0.0, int(r * 100) / 100.0))


def check_budget(profile: Profile) -> dict:
    """Refuse (ProfileError, one line) a telemetry set above its share of the UART, above STEADY_MAX_SHARE of
    the link (the radio's air rate, usually), or one that leaves too little for the parameter download."""
    b = budget(profile)
    t = profile.telemetry
    if b["total_bytes_per_s"] > b["allowed_bytes_per_s"]:
        raise ProfileError(
            f"{profile.source}: [telemetry] rate_hz = {t['rate_hz']:g} needs {b['total_bytes_per_s']:.0f} B/s but "
            f"{t['link_share']:g} of {t['baud']} baud allows {b['allowed_bytes_per_s']:.0f} B/s; lower rate_hz or raise baud")
    if b["total_bytes_per_s"] > STEADY_MAX_SHARE * b["limit_bytes_per_s"]:
        raise ProfileError(
            f"{profile.source}: [telemetry] rate_hz = {t['rate_hz']:g} needs {b['total_bytes_per_s']:.0f} B/s, over "
            f"{STEADY_MAX_SHARE:.0%} of the {b['limit_bytes_per_s']:g} B/s the link carries ([telemetry] radio_bytes_per_s "
            f"over the air); lower rate_hz or use a faster radio")
    if b["param_download_s"] > PARAM_DOWNLOAD_MAX_S:
        raise ProfileError(
            f"{profile.source}: [telemetry] rate_hz = {t['rate_hz']:g} leaves {b['param_bytes_per_s']:.0f} B/s of the link: "
            f"{b['params']} parameters would take {b['param_download_s']:.1f} s to download (at most "
            f"{PARAM_DOWNLOAD_MAX_S:g} s); lower rate_hz or use a faster radio")
    b["calibrating"] = budget(profile, calibrating=calibration_record(profile))
    return b
