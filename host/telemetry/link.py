"""The live logger: the port (reconnect with backoff), the status line, the uplink, the outputs."""
from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import serial

from .errors import TelemetryError, one_line
from .protocol import LOGGER_COMPID, LOGGER_SYSID, MODE_NAMES, VEHICLE_COMPID, VEHICLE_SYSID, mavlink2
from .scanner import Frame, FrameParser, ParserStats
from .signing import OK, REPLAYED, STALE, UNSIGNED, SignatureCheck, key_id, keep_clock, setup_mav_signing
from .uplink import ACK_TIMEOUTS_S, Command, CommandQueue, encode_command
from .writers import CSV_HEADER, RecordFile, StateRows, check_output_path, host_usec, same_file, text_of, tlog_record

READ_TIMEOUT_S = 0.05
BACKOFF_START_S, BACKOFF_MAX_S = 0.5, 5.0

STATUS_PERIOD_S = 0.5
GCS_HEARTBEAT_S = 1.0          # with --key: our signed HEARTBEAT, which also sets a rebooted vehicle's clock
BAUD_HINT_S = 5.0              # bytes but no frame for this long: suggest --baud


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
    signing: dict | None = None   # with --key: downlink frames by verdict (ok, unsigned, bad_signature, ...)
    cal_samples: int | None = None  # with --cal-out: calibration record samples (and those lost on the link)
    cal_lost: int = 0

    @property
    def commands_ok(self) -> bool:
        return all(c.result == "accepted" for c in self.commands)

    def line(self) -> str:
        s = self.stats
        txt = (f"abcdepth log: {s.frames} frames, {self.rows} rows, {s.crc_errors} CRC errors, "
               f"{s.bad_frames} bad frames, {s.lost} lost, {s.reboots} vehicle reboot{'' if s.reboots == 1 else 's'}, "
               f"{s.skipped_bytes} bytes skipped, "
               f"{self.duration_s:.1f} s")
        if self.reconnects:
            txt += f", {self.reconnects} reconnects"
        if self.signing is not None:
            refused = {k: v for k, v in self.signing.items() if k != OK and v}
            txt += f", {self.signing[OK]} signed frames ok" + \
                ("".join(f", {v} {k.replace('_', ' ')} refused" for k, v in refused.items()))
        if self.bad_records:
            txt += f", {self.bad_records} unreadable records"
        if self.cal_samples is not None:
            txt += f", calibration record {self.cal_samples} samples ({self.cal_lost} lost)"
        return txt + f" -> {self.out}"

    def as_json(self) -> dict:
        d = {"source": self.source, "out": self.out, "rows": self.rows, "duration_s": round(self.duration_s, 3),
             "reconnects": self.reconnects, "interrupted": self.interrupted, "bad_records": self.bad_records}
        d.update(self.stats.as_dict())
        d["commands"] = [c.as_dict() for c in self.commands]
        d["signing"] = dict(self.signing) if self.signing is not None else None
        d["calibration_record"] = None if self.cal_samples is None else {"samples": self.cal_samples,
                                                                          "lost": self.cal_lost}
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
    key: bytes | None = None   # MAVLink signing key: sign the uplink, check the downlink
    cal_out: Path | None = None   # the calibration record's CSV (time_s, depth_m, pwm_us), written at the end


def open_port(url: str, baud: int):
    return serial.serial_for_url(url, baudrate=baud, timeout=READ_TIMEOUT_S, write_timeout=2.0)


def read_some(port, n: int) -> bytes:
    """Up to n bytes, waiting at most the port's timeout. pyserial's socket:// read() keeps reading
    after the first chunk and, when it then meets the end of the stream, raises and drops what it
    had read: the vehicle's last frames before the link went away. On a socket, one recv only."""
    import select

    sock = getattr(port, "_socket", None)
    if sock is None:
        return port.read(n)
    if not select.select([sock], [], [], port.timeout or 0)[0]:
        return b""
    data = sock.recv(n)
    if not data:
        raise serial.SerialException("socket disconnected")
    return data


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
        self.parser = FrameParser(accept_v1=opts.accept_v1, accept_signed=opts.key is not None)
        self.rows = StateRows(opts.target[0])
        self.queue = CommandQueue(opts.commands, opts.target)
        self.summary = LogSummary(source=opts.port, out=str(opts.out), commands=self.queue.commands)
        self.status = StatusLine(self.err, not opts.quiet)
        self._mav = mavlink2.MAVLink(None, srcSystem=LOGGER_SYSID, srcComponent=LOGGER_COMPID)
        self._check = None
        if opts.key is not None:
            setup_mav_signing(self._mav, opts.key, link_id=0)
            self._check = SignatureCheck(opts.key)
            self.summary.signing = self._check.counts
        self._warned: set[str] = set()
        self.cal = None
        if opts.cal_out is not None:
            from .calrec import CalRecord

            self.cal = CalRecord(opts.target[0])
        self._next_hb = 0.0
        self._bytes_since_frame_t = None    # when bytes started arriving without a good frame since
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
        if o.cal_out is not None:
            check_output_path(o.cal_out, "--cal-out")
            if same_file(o.out, o.cal_out):
                raise TelemetryError(f"--cal-out {o.cal_out}: same file as --out; give it another name")
        if o.tlog is not None:
            check_output_path(o.tlog, "--tlog")
            if same_file(o.out, o.tlog):
                raise TelemetryError(f"--tlog {o.tlog}: same file as --out; give the .tlog another name")
        try:
            self.port = self._opener(o.port, o.baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TelemetryError(f"--port {o.port}: cannot open it ({one_line(exc)}); check the device name, "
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
                                + (f" and {o.tlog}" if o.tlog else "")
                                + (f"; signing with key {key_id(o.key)}" if o.key is not None else ""))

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
                self._gcs_heartbeat(now)
                if self.port is None:
                    continue
                try:
                    data = read_some(self.port, 4096)
                except (serial.SerialException, OSError) as exc:
                    self._port_lost(exc)
                    continue
                if data:
                    self._handle(self.parser.feed(data), host_usec())
                    self._baud_hint(time.monotonic())
                self._show_status(time.monotonic())
        except KeyboardInterrupt:
            self.summary.interrupted = True
        finally:
            self._finish()
        return self.summary

    def _commands(self, now: float) -> None:
        gave_up = self.queue.tick(now, self._send)
        if gave_up is not None:
            hint = " and that it has the same key (--key)" if self.opts.key is not None else \
                " (a vehicle built with a signing key ignores unsigned commands: give --key)"
            self.status.message(f"abcdepth log: {gave_up.describe()}: no COMMAND_ACK after {gave_up.tries} sends "
                                f"({sum(ACK_TIMEOUTS_S[:gave_up.tries]):.1f} s); check the radio link and that the "
                                f"vehicle runs{hint}")

    def _sign_clock(self) -> None:
        """Our next timestamp: the newest of our clock, the last we used + 1 and the newest we accepted."""
        if self._check is not None:
            keep_clock(self._mav)
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, self._check.timestamp + 1)

    def _gcs_heartbeat(self, now: float) -> None:
        """With --key, a signed GCS HEARTBEAT at 1 Hz: the vehicle learns the time from it after a reboot."""
        if self._check is None or self.port is None or now < self._next_hb:
            return
        self._next_hb = now + GCS_HEARTBEAT_S
        self._sign_clock()
        msg = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink2.MAV_STATE_ACTIVE, 3)
        raw = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._write(raw)

    def _write(self, raw: bytes) -> None:
        try:
            self.port.write(raw)
        except (serial.SerialException, OSError) as exc:
            self._port_lost(exc)
            return
        if self._tlog is not None:
            self._tlog.write(tlog_record(host_usec(), raw))

    def _send(self, cmd: Command) -> None:
        self._sign_clock()
        self._write(encode_command(self._mav, cmd, int((time.monotonic() - self._t0) * 1000), self.opts.target))

    def _warn_once(self, what: str, text: str) -> None:
        if what not in self._warned:
            self._warned.add(what)
            self.status.message(text)

    def _refuse(self, verdict: str, fr: Frame) -> None:
        """A downlink frame that failed the signature check: counted, warned about once, not logged."""
        if verdict == UNSIGNED:
            self._warn_once(UNSIGNED, f"abcdepth log: WARNING: the downlink is NOT signed (system "
                                      f"{fr.msg.get_srcSystem()}); its frames are not logged: build the firmware "
                                      "with make firmware SIGNING_KEY=FILE (the same key), or drop --key")
        elif verdict in (REPLAYED, STALE):
            self._warn_once(REPLAYED, f"abcdepth log: signed frames with old timestamps ({verdict}) refused: a "
                                      "replay, or a vehicle that rebooted and has not yet taken our clock")
        else:
            self._warn_once(verdict, "abcdepth log: WARNING: frames signed with another key refused (check --key)")

    def _baud_hint(self, now: float) -> None:
        if self._last_frame_t is not None and self._last_frame_t >= now - BAUD_HINT_S:
            self._bytes_since_frame_t = None
            return
        if self._bytes_since_frame_t is None:
            self._bytes_since_frame_t = now
        elif now - self._bytes_since_frame_t >= BAUD_HINT_S:
            self._warn_once("baud", f"abcdepth log: {self.parser.stats.skipped_bytes} bytes in "
                                    f"{now - self._bytes_since_frame_t:.0f} s but no MAVLink frame: check --baud "
                                    f"(now {self.opts.baud}; the vehicle uses its profile's [telemetry] baud)")

    def _handle(self, frames: list[Frame], host_us: int) -> None:
        now = time.monotonic()
        for fr in frames:
            self._last_frame_t = now
            self._bytes_since_frame_t = None
            if self._check is not None:
                verdict = self._check.check(fr.raw, fr.msg.get_srcSystem(), fr.msg.get_srcComponent())
                if verdict != OK:
                    self._refuse(verdict, fr)
                    continue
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
                self.status.message(f"vehicle {msg.get_srcSystem()}: [{level}] {text_of(msg.text)}")
            if self.cal is not None:
                self.cal.update(msg)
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
        self.status.message(f"abcdepth log: {self.opts.port}: port lost ({one_line(exc)}); reopening every "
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
            if self.cal is not None:
                from .calrec import write_record_csv

                self.summary.cal_samples, self.summary.cal_lost = self.cal.n, self.cal.lost
                if self.cal.n:
                    write_record_csv(self.cal, self.opts.cal_out)
            self.summary.duration_s = time.monotonic() - self._t0
