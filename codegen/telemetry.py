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

import subprocess
import sys
from pathlib import Path

from .profile import Profile, ProfileError

# what the vehicle sends per telemetry period, and per second, and the ABCSTATE layout
from .contract import ABCSTATE as ABCSTATE_FIELDS  # noqa: E402  (the layout's home: codegen/contract.py)
from .contract import ABCSTATE_ARRAY_ID, ABCSTATE_NAME  # noqa: E402
STATUSTEXT_PER_S = 1.0  # budget for fault/mode messages (worst case, rate-limited in the firmware)


def common_xml() -> Path:
    import pymavlink

    p = Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"
    if not p.exists():
        raise ProfileError("pymavlink's common.xml not found; reinstall pymavlink (pip install pymavlink)")
    return p


def generate_mavlink(out_dir: Path) -> Path:
    """Run mavgen (C, wire protocol 2.0) into out_dir once per pymavlink version; return the include dir."""
    import pymavlink

    out_dir = Path(out_dir)
    stamp = out_dir / ".pymavlink-version"
    version = getattr(pymavlink, "__version__", "unknown")
    if (out_dir / "common" / "mavlink.h").exists() and stamp.exists() and stamp.read_text() == version:
        return out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=C", "--wire-protocol=2.0",
                        f"--output={out_dir}", str(common_xml())], capture_output=True, text=True)
    if r.returncode != 0 or not (out_dir / "common" / "mavlink.h").exists():
        raise ProfileError(f"mavgen failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    stamp.write_text(version)
    return out_dir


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
}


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


def budget(profile: Profile, signed: bool = False, calibrating: dict | bool = False) -> dict:
    """Bytes per second of the telemetry set against the link's allowance (`signed`: every frame signed).

    `calibrating` (True, or a layout from calibration_record): the set during a calibration, where
    the calibration record (DEBUG_FLOAT_ARRAY "CALREC") replaces the controller's state array."""
    t = profile.telemetry
    sizes = frame_sizes(signed)
    per_s = {"HEARTBEAT": 1.0, "SCALED_PRESSURE": t["rate_hz"], "SERVO_OUTPUT_RAW": t["rate_hz"],
             "DEBUG_FLOAT_ARRAY": t["rate_hz"], "STATUSTEXT": STATUSTEXT_PER_S}
    if calibrating:
        lay = calibrating if isinstance(calibrating, dict) else calibration_record(profile)
        del sizes["DEBUG_FLOAT_ARRAY"], per_s["DEBUG_FLOAT_ARRAY"]
        sizes["CALREC"] = record_frame_bytes(lay["per_frame"], signed)
        per_s["CALREC"] = lay["frames_per_s"]
    rows = {k: {"bytes": sizes[k], "per_s": per_s[k], "bytes_per_s": sizes[k] * per_s[k]} for k in sizes}
    total = sum(r["bytes_per_s"] for r in rows.values())
    link = t["baud"] / 10.0
    radio = float(t["radio_bytes_per_s"])
    return {"messages": rows, "total_bytes_per_s": total, "link_bytes_per_s": link,
            "allowed_bytes_per_s": link * t["link_share"], "share_used": total / link,
            "radio_bytes_per_s": radio, "radio_share_used": total / radio}


def check_budget(profile: Profile) -> dict:
    """Refuse (ProfileError, one line) a telemetry set above its share of the UART or above the radio's air rate."""
    b = budget(profile)
    t = profile.telemetry
    if b["total_bytes_per_s"] > b["allowed_bytes_per_s"]:
        raise ProfileError(
            f"{profile.source}: [telemetry] rate_hz = {t['rate_hz']:g} needs {b['total_bytes_per_s']:.0f} B/s but "
            f"{t['link_share']:g} of {t['baud']} baud allows {b['allowed_bytes_per_s']:.0f} B/s; lower rate_hz or raise baud")
    if b["total_bytes_per_s"] > b["radio_bytes_per_s"]:
        raise ProfileError(
            f"{profile.source}: [telemetry] rate_hz = {t['rate_hz']:g} needs {b['total_bytes_per_s']:.0f} B/s but the radio "
            f"carries {b['radio_bytes_per_s']:g} B/s over the air ([telemetry] radio_bytes_per_s); lower rate_hz or use a "
            f"faster radio")
    b["calibrating"] = budget(profile, calibrating=calibration_record(profile))
    return b
