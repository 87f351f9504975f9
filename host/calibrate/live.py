"""`abcdepth calibrate --port`: the firmware's procedure run on a vehicle over its MAVLink link, recorded.

The ground station's side of docs/calibration.md "The firmware procedure": connect (a serial
device, a pty of `abcdepth vehicle`, socket://), send HEARTBEATs as the ground station (the
procedure's dead-man's switch), arm if needed, wait for depth control, send the envelope's centre
as the set-point, wait until the depth is inside the trigger lines, start the procedure
(MAV_CMD_USER_1, param1 = 1), show its progress, collect its record (DEBUG_FLOAT_ARRAY "CALREC")
and read how it ended (its STATUSTEXT and the record's last frame).  Ctrl-C sends the abort
command (param1 = 0) and waits for the vehicle to confirm.

`speed` is for a simulated vehicle running faster than real time (`abcdepth vehicle --speed K`):
the heartbeat period and the waits shrink by it, so that the vehicle's own timeouts see what they
would at real time.
"""
from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from codegen import calibration as cal
from codegen.contract import TELEMETRY_BY_LAW
from codegen.errors import AbcDepthError
from codegen.profile import Profile

from .procedure import Record


class LiveError(AbcDepthError):
    """The live run could not go on (no vehicle, refused start, aborted run); the message says why."""


@dataclass
class LiveResult:
    record: Record
    reason: str                    # "done", "time cap", or the abort's reason
    texts: list = field(default_factory=list)     # (vehicle time of the run, text) of the vehicle's CAL: texts
    lost: int = 0                  # record samples lost on the link (filled in)
    frames: int = 0
    wall_s: float = 0.0
    recoveries: int = 0            # as the vehicle counted them (its end text)

    @property
    def complete(self) -> bool:
        return self.reason in ("done", "time cap")


class _Progress:
    """One stderr line: stage, depth, PWM, time left (redrawn on a terminal, every 10 s of run otherwise)."""

    def __init__(self, stream):
        self.stream = stream
        self.tty = stream is not None and getattr(stream, "isatty", lambda: False)()
        self.last = -1e9

    def show(self, t_run: float, text: str, final: bool = False) -> None:
        if self.stream is None or (not final and t_run - self.last < (0.0 if self.tty else 10.0)):
            return
        self.last = t_run
        self.stream.write(("\r" if self.tty else "") + text + ("" if self.tty and not final else "\n"))
        self.stream.flush()

    def message(self, text: str) -> None:
        if self.stream is None:
            return
        self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
        self.stream.flush()


def _stage(table, entry: int, recovering: bool) -> str:
    if recovering:
        return "recovery"
    if entry >= len(table):
        return "end"
    u = table[entry][1]
    return "hold" if u == cal.HOLD_US else ("stair forward" if u > 0 else "stair reverse")


def run_live(profile: Profile, port_url: str, baud: int | None = None, key: bytes | None = None,
             speed: float = 1.0, progress=sys.stderr, sysid: int = 1, compid: int = 1,
             connect_timeout_s: float = 20.0, approach_timeout_s: float = 120.0, opener=None) -> LiveResult:
    """Run the procedure on the vehicle at `port_url`; return its record and how it ended.

    Raises LiveError (one line) when the vehicle does not answer, refuses the start, or the link
    fails; an aborted run returns with `complete` False (the caller decides)."""
    import serial

    from host.telemetry.calrec import CalRecord
    from host.telemetry.link import open_port, read_some
    from host.telemetry.protocol import LOGGER_COMPID, LOGGER_SYSID, mavlink2
    from host.telemetry.scanner import FrameParser
    from host.telemetry.signing import OK, SignatureCheck, keep_clock, setup_mav_signing
    from host.telemetry.uplink import Command, CommandQueue, encode_command
    from host.telemetry.writers import state_law, text_of

    c = profile.calibration
    env = cal.envelope(profile)
    table = cal.table(profile)
    speed = float(speed)
    if not speed > 0:
        raise LiveError("--speed must be > 0")
    baud = baud or profile.telemetry["baud"]
    hb_period = min(1.0, c["link_timeout_s"] / 4.0) / speed
    try:
        port = (opener or open_port)(port_url, baud)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LiveError(f"--port {port_url}: cannot open it ({exc}); check the device name, or give a pty of "
                        "abcdepth vehicle --pty or socket://host:port") from None
    try:
        port.timeout = min(0.05, hb_period / 4)   # a read must not hold back our heartbeat
    except (AttributeError, ValueError):
        pass
    parser = FrameParser(accept_signed=key is not None)
    mav = mavlink2.MAVLink(None, srcSystem=LOGGER_SYSID, srcComponent=LOGGER_COMPID)
    check = None
    if key is not None:
        setup_mav_signing(mav, key, link_id=0)
        check = SignatureCheck(key)
    prog = _Progress(progress)
    t0 = time.monotonic()
    state: dict = {}
    rec = CalRecord(sysid)
    texts: list = []
    next_hb = 0.0
    queue: CommandQueue | None = None
    phase = "connect"
    phase_t = t0
    reason: str | None = None
    end_seen_t: float | None = None
    last_rec_t: float | None = None
    abort_sent = False
    interrupted = False
    entry_seen = (-1, False, 0)    # (entry, recovering, the sample it began at), for the time left

    def write(raw: bytes) -> None:
        try:
            port.write(raw)
        except (serial.SerialException, OSError) as exc:
            raise LiveError(f"--port {port_url}: write failed ({exc}); the link went away") from None

    def send(cmd: Command) -> None:
        if check is not None:
            keep_clock(mav)
            mav.signing.timestamp = max(mav.signing.timestamp, check.timestamp + 1)
        write(encode_command(mav, cmd, int((time.monotonic() - t0) * 1000) + 1, (sysid, compid)))

    def heartbeat() -> None:
        if check is not None:
            keep_clock(mav)
            mav.signing.timestamp = max(mav.signing.timestamp, check.timestamp + 1)
        raw = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink2.MAV_STATE_ACTIVE, 3).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        write(raw)

    def start_queue(*cmds: Command) -> CommandQueue:
        return CommandQueue(list(cmds), (sysid, compid))

    def handle(frames, now: float) -> None:
        nonlocal reason, end_seen_t, last_rec_t
        for fr in frames:
            if check is not None and check.check(fr.raw, fr.msg.get_srcSystem(), fr.msg.get_srcComponent()) != OK:
                continue
            msg = fr.msg
            if msg.get_srcSystem() != sysid:
                continue
            t = msg.get_type()
            if t == "COMMAND_ACK" and queue is not None:
                queue.on_ack(msg, now)
            elif t == "STATUSTEXT":
                txt = text_of(msg.text)
                if txt.startswith("CAL: "):
                    texts.append((rec.n * (rec.period_us or 0) * 1e-6, txt))
                    prog.message(f"vehicle: {txt}")
                    body = txt[5:]
                    if body.startswith("done"):
                        reason = "done"
                    elif body.startswith("abort: "):
                        reason = body[7:].split(",")[0]
            elif state_law(msg) is not None:
                d = dict(zip(TELEMETRY_BY_LAW[state_law(msg)].fields, msg.data))
                state.update({k: d[k] for k in ("depth_m", "mode", "armed")})
            elif rec.update(msg):
                last_rec_t = now
                if rec.ended and end_seen_t is None:
                    end_seen_t = now
                last = rec.last
                if last is not None:
                    state["depth_m"] = last[0]

    try:
        while True:
            now = time.monotonic()
            if now >= next_hb:
                heartbeat()
                next_hb = now + hb_period
            try:
                data = read_some(port, 4096)
            except (serial.SerialException, OSError) as exc:
                raise LiveError(f"--port {port_url}: the link went away ({exc})") from None
            if data:
                handle(parser.feed(data), now)
            if queue is not None:
                gave_up = queue.tick(now, send)
                if gave_up is not None:
                    raise LiveError(f"{gave_up.describe()}: no COMMAND_ACK after {gave_up.tries} sends; check the "
                                    "link" + (" and the key (--key)" if key is not None else
                                              " (a vehicle built with a signing key needs --key)"))
                if queue.failed:
                    bad = next(cm for cm in queue.commands if cm.result not in ("accepted", "not sent"))
                    time.sleep(0.3 / speed)   # the refusal's STATUSTEXT follows its ack
                    if data := read_some(port, 4096):
                        handle(parser.feed(data), time.monotonic())
                    why = next((tx[len("CAL: refused: "):] for _, tx in reversed(texts)
                                if tx.startswith("CAL: refused: ")), None)
                    raise LiveError(f"{bad.describe()}: refused by the vehicle ({bad.result})"
                                    + (f": {why}" if why else ""))
            wall = now - phase_t                      # in this phase: wall seconds, and vehicle seconds
            elapsed = wall * speed
            if phase == "connect":
                if "mode" in state:
                    armed, mode = state["armed"] >= 0.5, int(state["mode"])
                    if not armed:
                        prog.message("calibrate: arming the vehicle")
                        queue = start_queue(Command("arm"))
                    phase, phase_t = "control", now
                elif wall > connect_timeout_s:
                    raise LiveError(f"--port {port_url}: no telemetry from vehicle {sysid} in {connect_timeout_s:g} s "
                                    f"(check the port, --baud {baud} and --key)")
            elif phase == "control":
                if (queue is None or queue.done) and int(state.get("mode", -1)) == 1 and state.get("armed", 0) >= 0.5:
                    prog.message(f"calibrate: depth control; set-point {env['centre_m']:g} m (the envelope's centre)")
                    queue = start_queue(Command("setpoint", float(env["centre_m"])))
                    phase, phase_t = "approach", now
                elif wall > connect_timeout_s + profile.firmware["arming_s"]:
                    raise LiveError(f"the vehicle is not in armed depth control after {wall:.0f} s (mode "
                                    f"{int(state.get('mode', -1))}); check its sensor and arming")
            elif phase == "approach":
                z = state.get("depth_m", math.nan)
                if queue.done and env["trigger_low_m"] <= z <= env["trigger_high_m"] \
                        and abs(z - env["centre_m"]) <= env["recovery_band_m"]:
                    prog.message(f"calibrate: at {z:.2f} m, inside the trigger lines "
                                 f"[{env['trigger_low_m']:g}, {env['trigger_high_m']:g}] m; starting")
                    queue = start_queue(Command("cal-start"))
                    phase, phase_t = "starting", now
                elif elapsed > approach_timeout_s and wall > 10.0:
                    raise LiveError(f"the vehicle did not reach the envelope's centre {env['centre_m']:g} m in "
                                    f"{approach_timeout_s:g} s (at {z:.2f} m)")
                prog.show(elapsed, f"calibrate: approaching {env['centre_m']:g} m, depth {z:5.2f} m")
            elif phase == "starting":
                if queue.done:
                    phase, phase_t = "running", now
                    last_rec_t = now
            elif phase == "running":
                if rec.n > 0:
                    t_run = rec.n * rec.period_us * 1e-6
                    if (rec.entry, rec.recovering) != entry_seen[:2]:   # a new entry, or a recovery began or ended
                        entry_seen = (rec.entry, rec.recovering, rec.n)
                    in_entry = 0.0 if rec.recovering else (rec.n - entry_seen[2]) * rec.period_us * 1e-6
                    left = sum(d for d, _ in table[rec.entry:]) * 1e-3 - in_entry
                    left = max(0.0, min(left, c["max_duration_s"] - t_run))
                    z, pwm = rec.last or (math.nan, math.nan)
                    prog.show(t_run, f"calibrate: {_stage(table, rec.entry, rec.recovering):<14s} entry "
                                     f"{rec.entry + 1:2d}/{len(table)}  depth {z:5.2f} m  PWM {pwm:6.1f} µs  "
                                     f"time left {left:5.1f} s  lost {rec.lost}")
                if end_seen_t is not None and (reason is not None or now - end_seen_t > max(1.0, 3.0 / speed)):
                    break
                if last_rec_t is not None and now - last_rec_t > max(3.0, max(5.0, 3 * c["link_timeout_s"]) / speed):
                    raise LiveError(f"no calibration record for {(now - last_rec_t) * speed:.0f} s; the link or the "
                                    "vehicle stopped (the vehicle aborts by itself without our heartbeat)")
            if not data:
                time.sleep(0.002)
    except KeyboardInterrupt:
        interrupted = True
    if interrupted:
        prog.message("calibrate: Ctrl-C: sending the abort command")
        abort_sent = True
        queue = start_queue(Command("cal-abort"))
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and not (queue.done and (
                phase != "running" or reason is not None     # the vehicle's end text
                or (end_seen_t is not None and time.monotonic() - end_seen_t > max(1.0, 3.0 / speed)))):
            now = time.monotonic()
            if now >= next_hb:
                heartbeat()
                next_hb = now + hb_period
            queue.tick(now, send)
            if data := read_some(port, 4096):
                handle(parser.feed(data), now)
        reason = reason or "abort command"
    try:
        port.close()
    except Exception:  # noqa: BLE001 - closing a port that went away
        pass
    if phase != "running" and not abort_sent:
        raise LiveError("interrupted before the calibration started")
    t, z, p, filled = rec.rows()
    if interrupted and phase != "running":
        raise LiveError("interrupted before the calibration started; the abort command was sent")
    events = [(tt, tx) for tt, tx in texts]
    recoveries = max([int(m.group(1)) for _, tx in texts if (m := re.search(r"(\d+) recoveries", tx))], default=0)
    record = Record(np.array(t), np.array(z), np.array(p), profile.neutral_us,
                    events=events, aborted=None if reason in ("done", "time cap") else reason)
    prog.show(0, f"calibrate: {reason}: {rec.n} samples ({rec.lost} lost on the link, filled), "
                 f"{rec.frames} frames", final=True)
    return LiveResult(record, reason or "record ended", texts, rec.lost, rec.frames, time.monotonic() - t0, recoveries)
