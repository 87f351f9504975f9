"""What the logger writes: one CSV row per ABCSTATE frame (StateRows), files written one whole
record per write (RecordFile: what a reader finds after a crash or a kill), and .tlog records."""
from __future__ import annotations

import math
import os
import struct
import time
from pathlib import Path

from .errors import TelemetryError
from codegen.contract import TELEMETRY_BY_LAW, law_of_array

from .protocol import VEHICLE_SYSID

# the ABC's own values (s ... d_m_us) are empty in a row from another law; `law` names the law that flew;
# `law_values` holds the law's own values of its array that have no column here, name=value;name=value
# (any law, a user's too; empty for the ABC, whose values are the columns s ... d_m_us)
CSV_COLUMNS = ("time_s", "depth_m", "setpoint_m", "error_m", "pwm_us", "pressure_mbar", "temperature_c",
               "fault", "mode", "armed", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us", "sat_events", "seq",
               "host_time_s", "servo1_raw_us", "law", "law_values")
CSV_HEADER = ",".join(CSV_COLUMNS) + "\n"


def _f32(x: float) -> str:
    """Shortest decimal that reads back as the same float32 (the telemetry is float32)."""
    if not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    for p in range(6, 10):
        s = f"{x:.{p}g}"
        if struct.unpack("<f", struct.pack("<f", float(s)))[0] == x:
            return s
    return repr(x)


def _int(x: float) -> str:
    return str(int(round(x))) if math.isfinite(x) else ""


def _usec(us: int) -> str:
    return f"{us // 1_000_000}.{us % 1_000_000:06d}"


def text_of(v) -> str:
    if isinstance(v, (bytes, bytearray)):
        v = bytes(v).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(v)


#: the arrays of law files the logger was told of (`abcdepth log --law FILE`): name -> (law name, layout)
_LAW_FILES: dict = {}


def register_law(path: str) -> str:
    """Decode the state array of the law file `path` too (its TELEMETRY); returns the array's name."""
    from codegen.contract import telemetry_for
    from codegen.law.trace import load_module

    arr = telemetry_for(str(Path(path).resolve()))
    _LAW_FILES[arr.name] = (str(load_module(str(Path(path).resolve())).NAME), arr)
    return arr.name


def _layout(msg):
    """(law name, layout) of a DEBUG_FLOAT_ARRAY that is a law's state array, else None."""
    if msg.get_type() != "DEBUG_FLOAT_ARRAY":
        return None
    name = text_of(msg.name)
    law = law_of_array(name)
    if law is not None and msg.array_id == TELEMETRY_BY_LAW[law].array_id:
        return law, TELEMETRY_BY_LAW[law]
    extra = _LAW_FILES.get(name)
    if extra is not None and msg.array_id == extra[1].array_id:
        return extra
    return None


def state_law(msg) -> str | None:
    """The controller law whose state array `msg` is (ABCSTATE, PIDSTATE, ...: codegen/contract.py, or a
    law file's given with --law), or None."""
    got = _layout(msg)
    return got[0] if got else None


def is_state(msg) -> bool:
    return state_law(msg) is not None


class StateRows:
    """One CSV line per ABCSTATE frame of the vehicle, with its latest pressure and servo output."""

    def __init__(self, sysid: int = VEHICLE_SYSID) -> None:
        self.sysid = sysid
        self._press: tuple[str, str] = ("", "")
        self._servo = ""
        self.last: dict | None = None          # the latest state, by field name (for the status line)

    def update(self, msg, host_us: int) -> str | None:
        if msg.get_srcSystem() != self.sysid:
            return None
        t = msg.get_type()
        if t == "SCALED_PRESSURE":
            self._press = (_f32(msg.press_abs), f"{msg.temperature / 100:.2f}")
            return None
        if t == "SERVO_OUTPUT_RAW":
            self._servo = str(msg.servo1_raw)
            return None
        got = _layout(msg)
        if got is None:
            return None
        law, arr = got
        d = dict(zip(arr.fields, msg.data))
        self.last = d
        from codegen.contract import TELEMETRY_APP_FIELDS

        own = ";".join(f"{k}={_f32(d[k])}" for k in arr.fields      # what has no column of its own
                       if k not in TELEMETRY_APP_FIELDS and k not in CSV_COLUMNS and k in d
                       and not k.startswith("spare_"))

        def f(key):
            return _f32(d[key]) if key in d else ""

        vals = (_usec(msg.time_usec), f("depth_m"), f("setpoint_m"), f("error_m"), f("pwm_us"),
                self._press[0], self._press[1], _int(d["fault_flags"]), _int(d["mode"]), _int(d["armed"]),
                f("s"), f("s_eps"), f("u_us"), f("theta_norm_us"), f("d_m_us"),
                _int(d["sat_events"]), str(msg.get_seq()), _usec(host_us), self._servo, law, own)
        return ",".join(vals) + "\n"


def check_output_path(path: Path, flag: str) -> Path:
    p = Path(path)
    if p.is_dir():
        raise TelemetryError(f"{flag} {p}: is a directory; give a file name inside it")
    parent = p.parent
    if not parent.is_dir():
        raise TelemetryError(f"{flag} {p}: directory {parent} does not exist; create it or choose another path")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise TelemetryError(f"{flag} {p}: not writable; choose another path")
    return p


def same_file(a: Path, b: Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()


class RecordFile:
    """A file written one whole record (a CSV line, a .tlog record) per os.write() call.

    What a reader finds, whatever stopped the writer:
    - a write that fails part-way (a full disk) is cut back to the last whole record (ftruncate)
      before the error is raised, so an error leaves only whole records;
    - a crash or a SIGINT/SIGTERM leaves only whole records (each is handed to the kernel in one call;
      the page cache outlives the process);
    - a SIGKILL can stop the kernel inside one write(): it copies a write page by page and gives up
      between two 4 KB pages when the process is being killed, so a record that crosses a page boundary
      can end up cut there (measured: about 2 % of kills of a process that does nothing but write).
      Nothing runs after a SIGKILL, so no writer can repair it: the file is whole records, then at
      most one cut record at its very end. Readers take whole lines only (whole_lines) and
      `abcdepth log --replay` reads a .tlog up to the cut. A power cut: add fsync (--fsync).
    """

    def __init__(self, path: Path, flag: str, header: str | None = None, fsync: bool = False) -> None:
        self.path, self.flag, self.fsync = Path(path), flag, fsync
        self._end = 0                  # bytes of whole records in the file
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise TelemetryError(f"{flag} {self.path}: cannot create it ({exc.strerror}); "
                                 "choose another path") from None
        if header:
            self.write(header.encode())

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self._fd, data)
            while n < len(data):      # only on a short write (disk nearly full); then retry the rest
                n += os.write(self._fd, data[n:])
            if self.fsync:
                os.fsync(self._fd)
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self._end)          # no part of this record stays behind
            except OSError:
                pass
            raise TelemetryError(f"{self.flag} {self.path}: write failed ({exc.strerror}); "
                                 "free some space or choose another path") from None
        self._end += len(data)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def whole_lines(text: str) -> str:
    """`text` up to and including its last newline: the whole lines of a file a RecordFile wrote (after a
    SIGKILL its last line may be cut; see RecordFile)."""
    return text[:text.rfind("\n") + 1]


def tlog_record(host_us: int, raw: bytes) -> bytes:
    """MAVProxy/pymavlink .tlog record: big-endian uint64 µs since the Unix epoch, then the frame."""
    return struct.pack(">Q", host_us) + raw


def host_usec() -> int:
    """Wall-clock µs for a .tlog timestamp; the low 2 bits are the link number (0) as mavutil writes it."""
    return (time.time_ns() // 1000) & ~3
