"""Telemetry logger: the vehicle's MAVLink 2 stream from a serial radio -> CSV (+ a MAVProxy .tlog).

The pieces, usable on their own:

- FrameParser: raw bytes in, good frames out. Never raises on any input. It frames the stream
  itself and hands each candidate frame to pymavlink's decoder (MAVLink.decode: CRC with
  CRC_EXTRA, payload unpacking). On a rejected candidate it drops one byte and scans again,
  so a damaged or truncated frame never swallows the intact frame behind it (pymavlink's own
  stream parser, parse_char/parse_buffer, consumes the damaged frame's declared length and
  loses the next frame with it).
- StateRows: one CSV row per ABCSTATE frame, with the latest SCALED_PRESSURE and SERVO_OUTPUT_RAW.
- RecordFile: an output file written one whole record per write() call.
- Command / encode_command: the uplink (set-point, arm, disarm) and its COMMAND_ACK matching.
- TelemetryLogger: the live loop (port, reconnect with backoff, status line, uplink, outputs).
- replay_tlog: a .tlog back into the same CSV, read through pymavlink.mavutil.
"""
from __future__ import annotations

import math
import os
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import serial
from pymavlink.dialects.v20 import common as mavlink2

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
LOGGER_SYSID, LOGGER_COMPID = 255, 190
STATE_NAME, STATE_ARRAY_ID = "ABCSTATE", 1

# DEBUG_FLOAT_ARRAY "ABCSTATE" data[] layout (index -> meaning), as the firmware sends it.
STATE_FIELDS = ("depth_m", "setpoint_m", "error_m", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us",
                "fault_flags", "sat_events", "mode", "pwm_us", "armed")
MODE_NAMES = {0: "arming", 1: "control", 2: "fault"}

CSV_COLUMNS = ("time_s", "depth_m", "setpoint_m", "error_m", "pwm_us", "pressure_mbar", "temperature_c",
               "fault", "mode", "armed", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us", "sat_events", "seq",
               "host_time_s", "servo1_raw_us")
CSV_HEADER = ",".join(CSV_COLUMNS) + "\n"

# SET_POSITION_TARGET_LOCAL_NED: ignore everything but z (no FORCE_SET bit).
SETPOINT_TYPE_MASK = sum(getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{n}_IGNORE")
                         for n in ("X", "Y", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE"))
MSG_ID_SETPOINT = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED   # 84; COMMAND_ACK.command for it
CMD_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM                    # 400

_V2, _V1 = 0xFD, 0xFE
_V2_OVERHEAD, _V1_OVERHEAD, _SIG_LEN = 12, 8, 13
_KNOWN_IDS = frozenset(mavlink2.mavlink_map)

READ_TIMEOUT_S = 0.05
BACKOFF_START_S, BACKOFF_MAX_S = 0.5, 5.0
ACK_TIMEOUT_S, ACK_TRIES = 1.0, 3
STATUS_PERIOD_S = 0.5


class TelemetryError(ValueError):
    """A user-facing error: one line naming the option and the fix."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# ---------------------------------------------------------------------------------------------
# Parsing


class Frame(NamedTuple):
    msg: object       # a decoded pymavlink message
    raw: bytes        # the frame exactly as received


@dataclass
class ParserStats:
    frames: int = 0          # good frames (CRC and length right, a message id of the common dialect)
    crc_errors: int = 0      # complete candidate frames whose checksum did not match
    bad_frames: int = 0      # candidates rejected otherwise: incompat flags (signed), unknown message id, bad payload
    truncated: int = 0       # candidates still incomplete when the stream ended or the port went away
    skipped_bytes: int = 0   # bytes outside good frames (noise, and the bytes of rejected candidates)
    lost: int = 0            # sequence numbers missing, per sender (sysid, compid), counted mod 256
    per_type: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"frames": self.frames, "crc_errors": self.crc_errors, "bad_frames": self.bad_frames,
                "truncated": self.truncated, "skipped_bytes": self.skipped_bytes, "lost": self.lost,
                "per_type": dict(sorted(self.per_type.items()))}


class SeqTracker:
    """Lost frames from the gaps in each sender's 8-bit sequence number."""

    def __init__(self) -> None:
        self._last: dict[tuple[int, int], int] = {}
        self.lost = 0

    def update(self, sysid: int, compid: int, seq: int) -> int:
        key = (sysid, compid)
        last = self._last.get(key)
        self._last[key] = seq
        if last is None:
            return 0
        gap = (seq - last - 1) % 256
        self.lost += gap
        return gap


class FrameParser:
    """Bytes in, good frames out; never raises. Feed chunks of any size; call flush() at the end.

    MAVLink 2 only unless accept_v1: the vehicle sends MAVLink 2, and a MAVLink 1 start byte (0xFE)
    in noise has a 1-byte message id that is usually known, so only the CRC-16 would stand between
    noise and a false frame; a MAVLink 2 candidate must also carry one of the dialect's 24-bit ids.
    Signed frames only if accept_signed: the vehicle does not sign, and the 13-byte signature is not
    covered by the CRC, so (without the key) a frame cut before its signature would pass and swallow
    the next 13 bytes, i.e. the start of the next frame."""

    def __init__(self, accept_v1: bool = False, accept_signed: bool = False) -> None:
        self.accept_v1, self.accept_signed = accept_v1, accept_signed
        self._starts = (_V2, _V1) if accept_v1 else (_V2,)
        self._mav = mavlink2.MAVLink(None, srcSystem=LOGGER_SYSID, srcComponent=LOGGER_COMPID)
        self._mav.robust_parsing = True
        self._buf = bytearray()
        self._seq = SeqTracker()
        self.stats = ParserStats()

    @property
    def pending(self) -> int:
        """Bytes held back: the start of a candidate frame that is not complete yet (< 280 bytes)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        return self._scan(final=False)

    def flush(self) -> list[Frame]:
        """End of stream: give up on an incomplete candidate and recover any frame behind it."""
        return self._scan(final=True)

    def _frame_len(self, i: int, n: int) -> int | None:
        """Length of the candidate frame at i; None: header incomplete; -1: not a frame start."""
        buf = self._buf
        if buf[i] == _V2:
            if n - i < 10:
                return None
            flags = buf[i + 2]
            if flags & ~mavlink2.MAVLINK_IFLAG_SIGNED or (flags and not self.accept_signed):
                return -1
            if (buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16) not in _KNOWN_IDS:
                return -1
            return buf[i + 1] + _V2_OVERHEAD + (_SIG_LEN if flags & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        if n - i < 6:
            return None
        if buf[i + 5] not in _KNOWN_IDS:
            return -1
        return buf[i + 1] + _V1_OVERHEAD

    def _decode(self, raw: bytes):
        try:
            msg = self._mav.decode(bytearray(raw))
        except mavlink2.MAVError as exc:
            return None, "crc" if "CRC" in str(exc.message) else "bad"
        except Exception:  # noqa: BLE001 - third-party decoder on hostile input: never let it escape
            return None, "bad"
        if msg.get_msgId() < 0:
            return None, "bad"
        return msg, None

    def _scan(self, final: bool) -> list[Frame]:
        buf, st, out = self._buf, self.stats, []
        n, i = len(buf), 0
        while i < n:
            if buf[i] not in self._starts:
                j = min((j for j in (buf.find(m, i) for m in self._starts) if j >= 0), default=n)
                st.skipped_bytes += j - i
                i = j
                continue
            flen = self._frame_len(i, n)
            if flen is None or (flen > 0 and i + flen > n):
                if not final:
                    break
                st.truncated += 1
            elif flen < 0:
                st.bad_frames += 1
            else:
                raw = bytes(buf[i:i + flen])
                msg, why = self._decode(raw)
                if msg is not None:
                    st.frames += 1
                    t = msg.get_type()
                    st.per_type[t] = st.per_type.get(t, 0) + 1
                    self._seq.update(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
                    st.lost = self._seq.lost
                    out.append(Frame(msg, raw))
                    i += flen
                    continue
                if why == "crc":
                    st.crc_errors += 1
                else:
                    st.bad_frames += 1
            st.skipped_bytes += 1   # drop the start byte of the rejected candidate; scan again from the next
            i += 1
        del buf[:i]
        return out


# ---------------------------------------------------------------------------------------------
# Rows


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


def _text(v) -> str:
    if isinstance(v, (bytes, bytearray)):
        v = bytes(v).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(v)


def is_state(msg) -> bool:
    return (msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.array_id == STATE_ARRAY_ID
            and _text(msg.name) == STATE_NAME)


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
        if not is_state(msg):
            return None
        d = dict(zip(STATE_FIELDS, msg.data))
        self.last = d
        f = _f32
        vals = (_usec(msg.time_usec), f(d["depth_m"]), f(d["setpoint_m"]), f(d["error_m"]), f(d["pwm_us"]),
                self._press[0], self._press[1], _int(d["fault_flags"]), _int(d["mode"]), _int(d["armed"]),
                f(d["s"]), f(d["s_eps"]), f(d["u_us"]), f(d["theta_norm_us"]), f(d["d_m_us"]),
                _int(d["sat_events"]), str(msg.get_seq()), _usec(host_us), self._servo)
        return ",".join(vals) + "\n"


# ---------------------------------------------------------------------------------------------
# Output files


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


def _same_file(a: Path, b: Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()


class RecordFile:
    """A file written one whole record per os.write() call (a killed writer leaves whole records)."""

    def __init__(self, path: Path, flag: str, header: str | None = None, fsync: bool = False) -> None:
        self.path, self.flag, self.fsync = Path(path), flag, fsync
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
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
            raise TelemetryError(f"{self.flag} {self.path}: write failed ({exc.strerror}); "
                                 "free some space or choose another path") from None

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def tlog_record(host_us: int, raw: bytes) -> bytes:
    """MAVProxy/pymavlink .tlog record: big-endian uint64 µs since the Unix epoch, then the frame."""
    return struct.pack(">Q", host_us) + raw


def host_usec() -> int:
    """Wall-clock µs for a .tlog timestamp; the low 2 bits are the link number (0) as mavutil writes it."""
    return (time.time_ns() // 1000) & ~3


# ---------------------------------------------------------------------------------------------
# Uplink


@dataclass
class Command:
    kind: str                    # "setpoint", "arm" or "disarm"
    value: float | None = None   # the depth for "setpoint", m (down positive)
    result: str = "not sent"     # accepted, or MAV_RESULT name without the prefix, "no ack", "not sent"
    tries: int = 0

    @property
    def ack_command(self) -> int:
        return MSG_ID_SETPOINT if self.kind == "setpoint" else CMD_ARM_DISARM

    def describe(self) -> str:
        return f"set-point {self.value:g} m" if self.kind == "setpoint" else self.kind

    def as_dict(self) -> dict:
        return {"command": self.kind, "value": self.value, "result": self.result, "tries": self.tries}


def encode_command(mav, cmd: Command, time_boot_ms: int, target: tuple[int, int]) -> bytes:
    """One uplink frame for cmd (its try number in COMMAND_LONG.confirmation, as the spec asks)."""
    ts, tc = target
    if cmd.kind == "setpoint":
        msg = mavlink2.MAVLink_set_position_target_local_ned_message(
            time_boot_ms & 0xFFFFFFFF, ts, tc, mavlink2.MAV_FRAME_LOCAL_NED, SETPOINT_TYPE_MASK,
            0.0, 0.0, float(cmd.value), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        msg = mavlink2.MAVLink_command_long_message(ts, tc, CMD_ARM_DISARM, min(cmd.tries, 255),
                                                    1.0 if cmd.kind == "arm" else 0.0, 0, 0, 0, 0, 0, 0)
    raw = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return raw


class CommandQueue:
    """Sends the commands one after another; each waits ACK_TIMEOUT_S for its COMMAND_ACK, ACK_TRIES sends.

    A refused or unanswered command stops the queue: the ones after it are not sent."""

    def __init__(self, commands: list[Command], target: tuple[int, int]) -> None:
        self.commands, self.target = list(commands), target
        self._i, self._sent_at = 0, None

    @property
    def current(self) -> Command | None:
        return self.commands[self._i] if self._i < len(self.commands) else None

    @property
    def done(self) -> bool:
        return self.current is None

    @property
    def failed(self) -> bool:
        return any(c.result not in ("accepted", "not sent") for c in self.commands)

    def tick(self, now: float, send: Callable[[Command], None]) -> Command | None:
        """Send or resend; returns the command if it just gave up on it."""
        c = self.current
        if c is None or (self._sent_at is not None and now - self._sent_at < ACK_TIMEOUT_S):
            return None
        if c.tries >= ACK_TRIES:
            c.result = "no ack"
            self._i = len(self.commands)
            return c
        send(c)
        c.tries += 1
        self._sent_at = now
        return None

    def on_ack(self, msg, now: float) -> Command | None:
        """A COMMAND_ACK from the vehicle; returns the command it settled."""
        c = self.current
        if c is None or c.tries == 0 or msg.get_srcSystem() != self.target[0] or msg.command != c.ack_command:
            return None
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            self._sent_at = now
            return None
        if msg.result == mavlink2.MAV_RESULT_ACCEPTED:
            c.result = "accepted"
            self._i += 1
        else:
            e = mavlink2.enums["MAV_RESULT"].get(msg.result)
            c.result = e.name.removeprefix("MAV_RESULT_") if e else f"result {msg.result}"
            self._i = len(self.commands)
        self._sent_at = None
        return c


# ---------------------------------------------------------------------------------------------
# Status line and summary


class StatusLine:
    """One stderr line rewritten with \\r; messages print above it."""

    def __init__(self, stream, enabled: bool) -> None:
        self.stream, self.enabled, self._width = stream, enabled, 0

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        self._width = max(self._width, len(text))
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()

    def _clear(self) -> None:
        if self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0

    def message(self, text: str) -> None:
        self._clear()
        self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        self._clear()
        self.stream.flush()


@dataclass
class LogSummary:
    source: str
    out: str
    rows: int = 0
    duration_s: float = 0.0
    reconnects: int = 0
    interrupted: bool = False
    bad_records: int = 0       # replay only: what mavutil returned as BAD_DATA / unknown
    stats: ParserStats = field(default_factory=ParserStats)
    commands: list[Command] = field(default_factory=list)

    @property
    def commands_ok(self) -> bool:
        return all(c.result == "accepted" for c in self.commands)

    def line(self) -> str:
        s = self.stats
        txt = (f"abcdepth log: {s.frames} frames, {self.rows} rows, {s.crc_errors} CRC errors, "
               f"{s.bad_frames} bad frames, {s.lost} lost, {s.skipped_bytes} bytes skipped, "
               f"{self.duration_s:.1f} s")
        if self.reconnects:
            txt += f", {self.reconnects} reconnects"
        if self.bad_records:
            txt += f", {self.bad_records} unreadable records"
        return txt + f" -> {self.out}"

    def as_json(self) -> dict:
        d = {"source": self.source, "out": self.out, "rows": self.rows, "duration_s": round(self.duration_s, 3),
             "reconnects": self.reconnects, "interrupted": self.interrupted, "bad_records": self.bad_records}
        d.update(self.stats.as_dict())
        d["commands"] = [c.as_dict() for c in self.commands]
        return d


# ---------------------------------------------------------------------------------------------
# The live logger


@dataclass
class LogOptions:
    port: str
    out: Path
    baud: int = 9600
    tlog: Path | None = None
    commands: list[Command] = field(default_factory=list)
    duration: float | None = None
    quiet: bool = False
    fsync: bool = False
    target: tuple[int, int] = (VEHICLE_SYSID, VEHICLE_COMPID)
    accept_v1: bool = False


def open_port(url: str, baud: int):
    return serial.serial_for_url(url, baudrate=baud, timeout=READ_TIMEOUT_S, write_timeout=2.0)


class TelemetryLogger:
    """Read the vehicle, write the CSV (and .tlog), send the uplink commands, survive the port going away.

    open() raises TelemetryError (and creates no output) when the outputs are unusable or the port
    cannot be opened; run() logs until the duration, stop(), Ctrl-C, or a failed command without a
    duration; it returns a LogSummary."""

    def __init__(self, opts: LogOptions, err=None, opener: Callable = open_port) -> None:
        self.opts = opts
        self.err = err if err is not None else sys.stderr
        self._opener = opener
        self.port = None
        self.parser = FrameParser(accept_v1=opts.accept_v1)
        self.rows = StateRows(opts.target[0])
        self.queue = CommandQueue(opts.commands, opts.target)
        self.summary = LogSummary(source=opts.port, out=str(opts.out), commands=self.queue.commands)
        self.status = StatusLine(self.err, not opts.quiet)
        self._mav = mavlink2.MAVLink(None, srcSystem=LOGGER_SYSID, srcComponent=LOGGER_COMPID)
        self._csv = self._tlog = None
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._heartbeat = None
        self._last_frame_t = None
        self._rate = deque(maxlen=12)
        self._next_status = 0.0
        self._lost_since = None
        self._backoff = BACKOFF_START_S
        self._next_try = 0.0

    # -- setup
    def open(self) -> None:
        o = self.opts
        check_output_path(o.out, "--out")
        if o.tlog is not None:
            check_output_path(o.tlog, "--tlog")
            if _same_file(o.out, o.tlog):
                raise TelemetryError(f"--tlog {o.tlog}: same file as --out; give the .tlog another name")
        try:
            self.port = self._opener(o.port, o.baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TelemetryError(f"--port {o.port}: cannot open it ({_one_line(exc)}); check the device name, "
                                 "that it is plugged in and not in use (and your access, e.g. group dialout), "
                                 "or give a URL such as socket://host:port") from None
        try:
            self._csv = RecordFile(o.out, "--out", CSV_HEADER, fsync=o.fsync)
            if o.tlog is not None:
                self._tlog = RecordFile(o.tlog, "--tlog", fsync=o.fsync)
        except TelemetryError:
            self._close_port()
            if self._csv is not None:
                self._csv.close()
                o.out.unlink(missing_ok=True)
            raise
        self._t0 = time.monotonic()
        if not o.quiet:
            self.status.message(f"abcdepth log: {o.port} at {o.baud} baud -> {o.out}"
                                + (f" and {o.tlog}" if o.tlog else ""))

    def stop(self) -> None:
        """Ask run() to end (thread-safe)."""
        self._stop.set()

    # -- the loop
    def run(self) -> LogSummary:
        if self._csv is None:
            self.open()
        deadline = None if self.opts.duration is None else self._t0 + self.opts.duration
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                if self.queue.done and self.queue.failed and self.opts.duration is None:
                    break
                if self.port is None:
                    self._try_reopen(now, deadline)
                    continue
                self._commands(now)
                if self.port is None:
                    continue
                try:
                    data = self.port.read(4096)
                except (serial.SerialException, OSError) as exc:
                    self._port_lost(exc)
                    continue
                if data:
                    self._handle(self.parser.feed(data), host_usec())
                self._show_status(time.monotonic())
        except KeyboardInterrupt:
            self.summary.interrupted = True
        finally:
            self._finish()
        return self.summary

    def _commands(self, now: float) -> None:
        gave_up = self.queue.tick(now, self._send)
        if gave_up is not None:
            self.status.message(f"abcdepth log: {gave_up.describe()}: no COMMAND_ACK after {gave_up.tries} sends "
                                f"({ACK_TIMEOUT_S:g} s each); check the radio link and that the vehicle runs")

    def _send(self, cmd: Command) -> None:
        raw = encode_command(self._mav, cmd, int((time.monotonic() - self._t0) * 1000), self.opts.target)
        try:
            self.port.write(raw)
        except (serial.SerialException, OSError) as exc:
            self._port_lost(exc)
            return
        if self._tlog is not None:
            self._tlog.write(tlog_record(host_usec(), raw))

    def _handle(self, frames: list[Frame], host_us: int) -> None:
        now = time.monotonic()
        for fr in frames:
            self._last_frame_t = now
            if self._tlog is not None:
                self._tlog.write(tlog_record(host_us, fr.raw))
            msg = fr.msg
            t = msg.get_type()
            if t == "COMMAND_ACK":
                c = self.queue.on_ack(msg, now)
                if c is not None:
                    verdict = "accepted" if c.result == "accepted" else f"REFUSED ({c.result}) by the vehicle"
                    self.status.message(f"abcdepth log: {c.describe()}: {verdict}")
            elif t == "HEARTBEAT" and msg.get_srcSystem() == self.opts.target[0]:
                self._heartbeat = msg
            elif t == "STATUSTEXT" and not self.opts.quiet:
                sev = mavlink2.enums["MAV_SEVERITY"].get(msg.severity)
                level = sev.name.removeprefix("MAV_SEVERITY_") if sev else msg.severity
                self.status.message(f"vehicle {msg.get_srcSystem()}: [{level}] {_text(msg.text)}")
            line = self.rows.update(msg, host_us)
            if line is not None:
                self._csv.write(line.encode())
                self.summary.rows += 1

    def _port_lost(self, exc: BaseException) -> None:
        self._handle(self.parser.flush(), host_usec())
        self._close_port()
        self._lost_since = time.monotonic()
        self._backoff = BACKOFF_START_S
        self._next_try = self._lost_since + self._backoff
        self.status.message(f"abcdepth log: {self.opts.port}: port lost ({_one_line(exc)}); reopening every "
                            f"{BACKOFF_START_S:g} s doubling to {BACKOFF_MAX_S:g} s, appending to {self.opts.out}")

    def _try_reopen(self, now: float, deadline: float | None) -> None:
        if now < self._next_try:
            wait = self._next_try - now
            if deadline is not None:
                wait = min(wait, max(0.0, deadline - now))
            self._show_status(now)
            time.sleep(min(wait, 0.1))
            return
        try:
            self.port = self._opener(self.opts.port, self.opts.baud)
        except (serial.SerialException, OSError, ValueError):
            self._backoff = min(self._backoff * 2, BACKOFF_MAX_S)
            self._next_try = time.monotonic() + self._backoff
            return
        self.summary.reconnects += 1
        self.status.message(f"abcdepth log: {self.opts.port}: reopened after {now - self._lost_since:.1f} s")
        self._lost_since = None

    def _show_status(self, now: float) -> None:
        if not self.status.enabled or now < self._next_status:
            return
        self._next_status = now + STATUS_PERIOD_S
        st = self.parser.stats
        self._rate.append((now, st.frames))
        t0, f0 = self._rate[0]
        rate = (st.frames - f0) / (now - t0) if now > t0 else 0.0
        d = self.rows.last
        depth = f"{d['depth_m']:.3f} m" if d else "-"
        txt = f"{st.frames} frames {rate:.1f}/s  CRC {st.crc_errors}  lost {st.lost}  depth {depth}"
        if d:
            txt += f"  {MODE_NAMES.get(int(d['mode']) if math.isfinite(d['mode']) else -1, '?')}"
            txt += " armed" if d["armed"] >= 0.5 else ""
        if self.port is None:
            txt += f"  PORT LOST, retry in {max(0.0, self._next_try - now):.1f} s"
        elif self._last_frame_t is not None and now - self._last_frame_t > 2.0:
            txt += f"  no data for {now - self._last_frame_t:.0f} s"
        self.status.show(txt)

    def _close_port(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001 - the port is already gone
                pass
            self.port = None

    def _finish(self) -> None:
        try:
            if self._csv is not None:
                self._handle(self.parser.flush(), host_usec())
        finally:
            self._close_port()
            for f in (self._csv, self._tlog):
                if f is not None:
                    f.close()
            self.status.end()
            self.summary.stats = self.parser.stats
            self.summary.duration_s = time.monotonic() - self._t0


# ---------------------------------------------------------------------------------------------
# Replay


def replay_tlog(tlog: Path, out: Path, sysid: int = VEHICLE_SYSID) -> LogSummary:
    """A .tlog (MAVProxy format) back into the CSV, read with pymavlink.mavutil.mavlink_connection.

    The output appears only when the replay succeeded (written to a temporary name, then renamed)."""
    tlog, out = Path(tlog), Path(out)
    if not tlog.is_file():
        raise TelemetryError(f"--replay {tlog}: no such file; give a .tlog written by abcdepth log --tlog or MAVProxy")
    if tlog.stat().st_size == 0:
        raise TelemetryError(f"--replay {tlog}: empty file; give a .tlog with recorded frames")
    check_output_path(out, "--out")
    if _same_file(tlog, out):
        raise TelemetryError(f"--out {out}: same file as --replay; give the CSV another name")
    from pymavlink import mavutil

    t0 = time.monotonic()
    summary = LogSummary(source=str(tlog), out=str(out))
    rows, seq, stats = StateRows(sysid), SeqTracker(), summary.stats
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    conn, f = None, None
    try:
        try:
            conn = mavutil.mavlink_connection(str(tlog.resolve()))  # absolute: no 'tcp:'-style prefix
        except Exception as exc:  # noqa: BLE001 - mavutil raises anything on a foreign file
            raise TelemetryError(f"--replay {tlog}: cannot read it as a .tlog ({_one_line(exc)})") from None
        if not isinstance(conn, mavutil.mavlogfile):
            raise TelemetryError(f"--replay {tlog}: mavutil reads this name as a {type(conn).__name__}, not a "
                                 "telemetry log; give the capture a .tlog name")
        f = RecordFile(tmp, "--out", CSV_HEADER)
        while True:
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # noqa: BLE001
                raise TelemetryError(f"--replay {tlog}: garbled after {stats.frames} frames ({_one_line(exc)}); "
                                     "is it a .tlog (8-byte timestamp + MAVLink frame records)?") from None
            if msg is None:
                break
            t = msg.get_type()
            if t == "BAD_DATA" or msg.get_msgId() < 0:
                summary.bad_records += 1
                continue
            stats.frames += 1
            stats.per_type[t] = stats.per_type.get(t, 0) + 1
            seq.update(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
            line = rows.update(msg, int(round(msg._timestamp * 1e6)))
            if line is not None:
                f.write(line.encode())
                summary.rows += 1
        stats.lost = seq.lost
        if stats.frames == 0:
            raise TelemetryError(f"--replay {tlog}: no MAVLink frame in it; is it a .tlog "
                                 "(8-byte big-endian µs timestamp + frame records)?")
        if summary.rows == 0:
            raise TelemetryError(f"--replay {tlog}: {stats.frames} frames but no ABCSTATE state "
                                 "(DEBUG_FLOAT_ARRAY name ABCSTATE); is it a log of this vehicle?")
        f.close()
        f = None
        os.replace(tmp, out)
    finally:
        if f is not None:
            f.close()
        tmp.unlink(missing_ok=True)
        if conn is not None:
            try:
                conn.close()
            except Exception:  # noqa: BLE001
                pass
    summary.duration_s = time.monotonic() - t0
    return summary
