"""abcdepth log / plot end to end: a fake vehicle (pymavlink's encoder) on a real pty or TCP socket,
the logger in its own process (`python -m host.telemetry log ...`).

The fake vehicle is written from the telemetry spec, not from host.telemetry, so a logger that
reads the wrong field, drops frames, keeps damaged ones or miscounts fails here."""
import io
import json
import math
import mmap
import os
import random
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[2]
MARKERS = (0xFD, 0xFE)
# data[] of DEBUG_FLOAT_ARRAY "ABCSTATE" (array_id 1), as the firmware sends it
STATE = ("depth_m", "setpoint_m", "error_m", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us", "fault_flags",
         "sat_events", "mode", "pwm_us", "armed")
Z_ONLY_MASK = sum(getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{n}_IGNORE")
                  for n in ("X", "Y", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE"))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ----------------------------------------------------------------------------------------- links


class PtyLink:
    """The vehicle's end of a real pty pair; the logger opens the slave by name."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.name = os.ttyname(self.slave)
        os.set_blocking(self.master, False)
        self.stop = threading.Event()

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
                view = view[n:]
            except BlockingIOError:
                if self.stop.is_set():
                    return
                time.sleep(0.0005)
            except OSError:
                return

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        self.stop.set()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class SocketLink:
    def __init__(self, sock):
        self.sock = sock
        self.stop = threading.Event()

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def read(self) -> bytes:
        if not select.select([self.sock], [], [], 0)[0]:
            return b""
        try:
            return self.sock.recv(4096)
        except OSError:
            return b""


# ---------------------------------------------------------------------------------- fake vehicle


class FakeVehicle(threading.Thread):
    """Per period SCALED_PRESSURE, SERVO_OUTPUT_RAW, ABCSTATE (HEARTBEAT every 5th); answers the uplink."""

    def __init__(self, link, n_states, period=0.004, answer=True, limits=(0.0, 2.0), k0=0, seq0=0):
        super().__init__(daemon=True)
        self.link, self.n_states, self.period, self.answer, self.limits, self.k0 = \
            link, n_states, period, answer, limits, k0
        self.enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.enc.seq = seq0
        self.dec = mavlink2.MAVLink(None)
        self.dec.robust_parsing = True
        self.states = []      # (time_usec, seq, [13 float32 values]) of every ABCSTATE written
        self.uplink = []      # every message the logger sent
        self.uplink_t = []    # when each arrived (monotonic)
        self.setpoint, self.armed = 0.5, 0
        self.done = threading.Event()
        self.stop = threading.Event()

    def frame(self, msg) -> bytes:
        raw = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) % 256
        return raw

    def period_frames(self, k: int) -> bytes:
        depth = f32(0.6 + 0.25 * math.sin(k / 11.0) + k * 1e-4)
        vals = [depth, self.setpoint, depth - self.setpoint, 0.01 * k, 0.002, 3.5 + k, 100.0 + k / 7,
                -2.25 + k / 3, float(k % 3 == 2), float(k // 10), 1.0 if self.armed else 0.0,
                1480.0 + (k % 50), float(self.armed)]
        vals = [f32(v) for v in vals]
        t_us = 5_000_000 + k * 500_000
        out = self.frame(mavlink2.MAVLink_scaled_pressure_message(k * 500, 1013.25 + depth * 98.1, 0.0, 1850 + k))
        out += self.frame(mavlink2.MAVLink_servo_output_raw_message(t_us, 0, 1400 + k % 200, 0, 0, 0, 0, 0, 0, 0))
        seq = self.enc.seq
        out += self.frame(mavlink2.MAVLink_debug_float_array_message(t_us, b"ABCSTATE", 1, vals + [0.0] * 45))
        self.states.append((t_us, seq, vals))
        if k % 5 == 0:
            base = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            out += self.frame(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_GENERIC, base, 0,
                mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY, 3))
        return out

    def serve_uplink(self) -> None:
        for m in self.dec.parse_buffer(self.link.read()) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.uplink.append(m)
            self.uplink_t.append(time.monotonic())
            if not self.answer:
                continue
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.target_system == 1:
                ok = self.limits[0] <= m.z <= self.limits[1]
                if ok:
                    self.setpoint = f32(m.z)
                res = mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_DENIED
                self.link.write(self.frame(mavlink2.MAVLink_command_ack_message(84, res)))
            elif m.get_type() == "COMMAND_LONG" and m.target_system == 1 and m.command == 400:
                self.armed = int(m.param1 == 1.0)
                self.link.write(self.frame(mavlink2.MAVLink_command_ack_message(400, mavlink2.MAV_RESULT_ACCEPTED)))

    def run(self):
        k = 0
        while not self.stop.is_set():
            self.serve_uplink()
            if k < self.n_states:
                self.link.write(self.period_frames(self.k0 + k))
                k += 1
                if k == self.n_states:
                    self.done.set()
            time.sleep(self.period)


# ---------------------------------------------------------------------------------------- helpers


def start_logger(tmp_path, *args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    err = open(tmp_path / "stderr.txt", "w")
    p = subprocess.Popen([sys.executable, "-m", "host.telemetry", "log", *args], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=err, text=True)
    p.err_file = err
    return p


def finish(p, timeout=15):
    out, _ = p.communicate(timeout=timeout)
    p.err_file.close()
    return p.returncode, out, Path(p.err_file.name).read_bytes().decode()  # keep the \r of the status line


def wait_for(cond, timeout=10.0, what="condition"):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def err_text(p) -> str:
    """What the logger wrote to its stderr so far."""
    p.err_file.flush()
    return Path(p.err_file.name).read_bytes().decode()


def cut_tail(data: bytes, whole: int) -> bytes:
    """The bytes after the `whole` ones: empty, or (a SIGKILL inside a write, host/telemetry/writers.py
    RecordFile) one cut record that ends where the kernel stops a write, at a page boundary of the file."""
    tail = data[whole:]
    assert not tail or len(data) % mmap.PAGESIZE == 0, f"a cut record ends at {len(data)}, not at a page boundary"
    return tail


def read_csv(path: Path, killed: bool = False):
    """Header and rows (dicts of strings); every line must be complete (killed: but a cut last line)."""
    text = path.read_text()
    if killed:
        whole = text[:text.rfind("\n") + 1]
        cut_tail(text.encode(), len(whole.encode()))
        text = whole
    assert text.endswith("\n"), "the CSV ends inside a line"
    lines = text.splitlines()
    header = lines[0].split(",")
    rows = []
    for ln in lines[1:]:
        cells = ln.split(",")
        assert len(cells) == len(header), f"incomplete line {ln!r}"
        rows.append(dict(zip(header, cells)))
    return header, rows


def last_line(path: Path) -> str:
    """The last whole line of a file being written."""
    text = path.read_text()
    lines = text[:text.rfind("\n") + 1].splitlines()
    return lines[-1] if lines else ""


def n_rows(path: Path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 1)
    except FileNotFoundError:
        return 0


def assert_rows_match(rows, states):
    """Each CSV row is the ABCSTATE the vehicle sent, field by field (float32 exact)."""
    assert len(rows) == len(states)
    for r, (t_us, seq, vals) in zip(rows, states):
        v = dict(zip(STATE, vals))
        assert round(float(r["time_s"]) * 1e6) == t_us
        assert int(r["seq"]) == seq
        for col in ("depth_m", "setpoint_m", "error_m", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us", "pwm_us"):
            assert f32(float(r[col])) == v[col], (col, r[col], v[col])
        assert int(r["fault"]) == v["fault_flags"] and int(r["mode"]) == v["mode"]
        assert int(r["armed"]) == v["armed"] and int(r["sat_events"]) == v["sat_events"]


def read_tlog(path: Path, killed: bool = False):
    """(µs timestamp, frame bytes) records: 8-byte big-endian time, then one MAVLink 2 frame (killed: the
    last record may be cut)."""
    data, recs, i = path.read_bytes(), [], 0
    while i < len(data):
        n = data[i + 9] + 12 + (13 if data[i + 10] & 1 else 0) if i + 11 <= len(data) else None
        if n is None or i + 8 + n > len(data):
            assert killed, "partial record at the end"
            cut_tail(data, i)
            break
        (us,) = struct.unpack(">Q", data[i:i + 8])
        assert data[i + 8] == 0xFD
        recs.append((us, data[i + 8:i + 8 + n]))
        i += 8 + n
    return recs


@pytest.fixture
def pty():
    link = PtyLink()
    yield link
    link.close()


# -------------------------------------------------------------------------------------------- tests


def test_live_pty_setpoint_arm_every_frame_tlog_and_replay(tmp_path, pty):
    csv, tlog = tmp_path / "dive.csv", tmp_path / "dive.tlog"
    t_start = time.time()
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--tlog", str(tlog),
                     "--setpoint", "0.8", "--arm", "--json-summary")
    veh = FakeVehicle(pty, n_states=80)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        wait_for(lambda: n_rows(csv) >= 80, what="80 rows")
        wait_for(lambda: "arm: accepted" in err_text(p) and "\r" in err_text(p), what="the acks and the status line")
        p.send_signal(signal.SIGINT)
        rc, out, err = finish(p)
    finally:
        veh.stop.set()
        p.kill()
    t_end = time.time()
    assert rc == 0, err
    summ = json.loads(out)
    assert [(c["command"], c["result"]) for c in summ["commands"]] == [("setpoint", "accepted"), ("arm", "accepted")]
    assert summ["rows"] == 80 and summ["crc_errors"] == 0 and summ["lost"] == 0 and summ["interrupted"]
    assert summ["frames"] == 80 * 3 + 16 + 2   # pressure, servo, state per period; heartbeats; two acks
    assert "set-point 0.8 m: accepted" in err and "arm: accepted" in err
    assert "\r" in err and "frames" in err and "CRC" in err            # the live status line
    assert any(ln.startswith("abcdepth log: ") and " 80 rows, 0 CRC errors" in ln for ln in err.splitlines())

    # the uplink, as the vehicle received it: set-point first, then arm
    ups = [m for m in veh.uplink if m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG")]
    assert [m.get_type() for m in ups] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    sp, arm = ups
    assert (sp.get_srcSystem(), sp.get_srcComponent()) == (255, 190)
    assert (sp.target_system, sp.target_component, sp.coordinate_frame) == (1, 1, mavlink2.MAV_FRAME_LOCAL_NED)
    assert sp.type_mask == Z_ONLY_MASK == 0b0000_1101_1111_1011 and f32(sp.z) == f32(0.8)
    assert (arm.command, arm.target_system, arm.target_component, arm.param1) == (400, 1, 1, 1.0)

    # every ABCSTATE the vehicle sent, in order; the vehicle applied the set-point and arming
    header, rows = read_csv(csv)
    assert header[:17] == ["time_s", "depth_m", "setpoint_m", "error_m", "pwm_us", "pressure_mbar", "temperature_c",
                           "fault", "mode", "armed", "s", "s_eps", "u_us", "theta_norm_us", "d_m_us", "sat_events",
                           "seq"]
    assert_rows_match(rows, veh.states)
    assert float(rows[-1]["setpoint_m"]) == pytest.approx(0.8) and rows[-1]["armed"] == "1"
    last_k = 79
    assert float(rows[-1]["temperature_c"]) == pytest.approx((1850 + last_k) / 100)
    assert int(rows[-1]["servo1_raw_us"]) == 1400 + last_k

    # .tlog: MAVProxy records, wall-clock µs, every vehicle frame byte for byte, plus the uplink
    recs = read_tlog(tlog)
    for us, _ in recs:
        assert t_start * 1e6 - 1e6 <= us <= t_end * 1e6 + 1e6 and us & 3 == 0
    vehicle_states = [raw for _, raw in recs if raw[5] == 1 and raw[7:10] == bytes([350 & 255, 350 >> 8, 0])]
    assert len(vehicle_states) == 80
    dec = mavlink2.MAVLink(None)
    assert [dec.decode(bytearray(r)).time_usec for r in vehicle_states] == [s[0] for s in veh.states]
    assert sum(1 for _, raw in recs if raw[5] == 255) == 2          # our two uplink frames
    host_times = [r["host_time_s"] for r in rows]
    state_times = [f"{us // 10**6}.{us % 10**6:06d}" for us, raw in recs if raw in vehicle_states]
    assert host_times == state_times

    # mavutil (MAVProxy/MAVExplorer's reader) sees the same states; replay gives the same CSV bytes
    conn = mavutil.mavlink_connection(str(tlog))
    got = []
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "DEBUG_FLOAT_ARRAY":
            got.append((m.time_usec, round(m._timestamp * 1e6)))
    assert [g[0] for g in got] == [s[0] for s in veh.states]
    csv2 = tmp_path / "replay.csv"
    r = subprocess.run([sys.executable, "-m", "host.telemetry", "log", "--replay", str(tlog), "--out", str(csv2),
                        "--json-summary"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["rows"] == 80
    assert csv2.read_bytes() == csv.read_bytes()


def test_refused_setpoint_exit_1_but_logs_for_duration(tmp_path, pty):
    csv = tmp_path / "d.csv"
    t0 = time.monotonic()
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--setpoint", "5", "--duration", "1.5",
                     "--quiet", "--json-summary")
    veh = FakeVehicle(pty, n_states=10_000, period=0.01)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        rc, out, err = finish(p)
    finally:
        veh.stop.set()
        p.kill()
    assert rc == 1
    assert time.monotonic() - t0 >= 1.5
    assert "set-point 5 m: REFUSED (DENIED)" in err and "\r" not in err
    summ = json.loads(out)
    assert summ["commands"] == [{"command": "setpoint", "value": 5.0, "result": "DENIED", "tries": 1}]
    _, rows = read_csv(csv)
    assert len(rows) >= 20 and all(float(r["setpoint_m"]) == 0.5 for r in rows)   # kept logging, set-point unchanged


def test_no_ack_resends_then_exit_1(tmp_path, pty):
    csv = tmp_path / "n.csv"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--disarm", "--quiet")
    veh = FakeVehicle(pty, n_states=10_000, period=0.01, answer=False)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        rc, out, err = finish(p, timeout=30)     # no --duration: it gives up and ends by itself
    finally:
        veh.stop.set()
        p.kill()
    assert rc == 1
    assert "disarm: no COMMAND_ACK after 8 sends (6.0 s)" in err
    cmds = [m for m in veh.uplink if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.param1, m.confirmation) for m in cmds] == [(400, 0.0, k) for k in range(8)]
    # resent with backoff: 0.3 s, then 1.25 times longer each time, at most 1.5 s
    gaps = [b - a for a, b in zip(veh.uplink_t, veh.uplink_t[1:])]
    for got, want in zip(gaps, [0.3, 0.375, 0.469, 0.586, 0.732, 0.916, 1.144]):
        assert want - 0.02 <= got <= want + 0.2, gaps
    assert n_rows(csv) > 0


def build_damaged_stream(seed=7, periods=120):
    """Vehicle frames with marker-free garbage between them, flipped bits, truncated frames and a noise burst.

    Returns the bytes and the truth: intact frames, intact states (depth, seq), damaged states' depths."""
    rng = random.Random(seed)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def frame(msg):
        raw = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256
        return raw

    def garbage(n):
        return bytes(rng.choice([b for b in range(256) if b not in MARKERS]) for _ in range(n))

    out, intact, states, damaged = bytearray(), [], [], {"flip": [], "trunc": []}
    for k in range(periods + 1):
        sentinel = k == periods
        depth = f32(9.5 if sentinel else 1.0 + k * 0.001)
        vals = [depth, 0.65, depth - 0.65] + [float(k)] * 10
        batch = [(frame(mavlink2.MAVLink_scaled_pressure_message(k, 1013.0 + k, 0.0, 2000)), None),
                 (frame(mavlink2.MAVLink_servo_output_raw_message(k, 0, 1500, 0, 0, 0, 0, 0, 0, 0)), None)]
        batch.append((frame(mavlink2.MAVLink_debug_float_array_message(1000 * k, b"ABCSTATE", 1, vals + [0.0] * 45)),
                      depth))
        if k % 4 == 0:
            batch.append((frame(mavlink2.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3)), None))
        for raw, dep in batch:
            clean = not any(b in MARKERS for b in raw[1:])
            r = rng.random()
            if dep is not None and clean and 3 <= k < periods - 3 and r < 0.25:
                if r < 0.12:      # one flipped bit in the payload or checksum (a CRC-16 always sees it)
                    while True:
                        pos, bit = rng.randrange(10, len(raw)), 1 << rng.randrange(8)
                        if raw[pos] ^ bit not in MARKERS:
                            break
                    bad = bytearray(raw)
                    bad[pos] ^= bit
                    out += bad
                    damaged["flip"].append(dep)
                else:             # header intact, tail cut
                    out += raw[:rng.randrange(10, len(raw) - 1)]
                    damaged["trunc"].append(dep)
            else:
                out += raw
                intact.append(raw)
                if dep is not None:
                    states.append((dep, raw[4]))
            if rng.random() < 0.3:
                out += garbage(rng.randrange(1, 40))
        if k == periods // 2:
            out += garbage(6000)          # a long burst of noise
    return bytes(out), intact, states, damaged


def test_damaged_stream_keeps_every_intact_frame_and_counts(tmp_path, pty):
    stream, intact, states, damaged = build_damaged_stream()
    n_damaged = len(damaged["flip"]) + len(damaged["trunc"])
    assert len(damaged["flip"]) >= 3 and len(damaged["trunc"]) >= 3
    csv = tmp_path / "g.csv"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--quiet", "--json-summary")
    try:
        wait_for(csv.exists, what="the logger to open the port")
        rng = random.Random(1)
        i = 0
        while i < len(stream):                       # arbitrary chunk boundaries
            n = rng.randrange(1, 700)
            pty.write(stream[i:i + n])
            i += n
        wait_for(lambda: csv.read_text().endswith(("\n0.120000,9.5,")) or "\n0.120000,9.5," in csv.read_text(),
                 what="the last (sentinel) row")
        p.send_signal(signal.SIGINT)
        rc, out, err = finish(p)
    finally:
        p.kill()
    assert rc == 0, err
    summ = json.loads(out)
    assert summ["frames"] == len(intact)
    assert summ["crc_errors"] == n_damaged
    assert summ["bad_frames"] == 0 and summ["truncated"] == 0
    assert summ["lost"] == n_damaged                              # each damaged frame took a sequence number
    assert summ["skipped_bytes"] == len(stream) - sum(map(len, intact))
    assert summ["rows"] == len(states)
    assert f"{n_damaged} CRC errors" in err and f"{n_damaged} lost" in err
    _, rows = read_csv(csv)
    assert [(f32(float(r["depth_m"])), int(r["seq"])) for r in rows] == states
    got = {f32(float(r["depth_m"])) for r in rows}
    assert not got & set(damaged["flip"] + damaged["trunc"])


def _hb(status):
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0,
                                              status, 3)


def _frames(seqs, boot_at=(), sysid=1):
    """One frame per sequence number: a boot HEARTBEAT where the number's index is in boot_at, else SCALED_PRESSURE."""
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = b""
    for i, q in enumerate(seqs):
        enc.seq = q
        msg = _hb(mavlink2.MAV_STATE_BOOT) if i in boot_at else \
            mavlink2.MAVLink_scaled_pressure_message(i, 1013.0, 0.0, 1500)
        out += msg.pack(enc)
    return out


def test_a_vehicle_reboot_counts_as_a_reboot_not_as_lost_frames():
    from host.telemetry.link import LogSummary
    from host.telemetry.scanner import FrameParser

    def run(seqs, boot_at):
        p = FrameParser()
        p.feed(_frames(seqs, boot_at))
        return p.stats.lost, p.stats.reboots

    first = list(range(0, 210))                      # 210 frames of one boot (the first one a boot heartbeat)
    # a reboot: sequence back to 0 with the boot heartbeat; the old logger counted (0 - 209 - 1) % 256 = 46
    assert run(first + list(range(0, 40)), {0, 210}) == (0, 1)
    # the reboot's first frames (0..2, the boot heartbeat among them) lost: 3 lost, 1 reboot, once the
    # next boot heartbeat (the firmware sends BOOT while arming) arrives
    assert run(first + list(range(3, 40)), {0, 217}) == (3, 1)
    # a reboot where the boot heartbeat 0 arrived but frames 1, 2 did not
    assert run(first + [0] + list(range(3, 40)), {0, 210}) == (2, 1)
    # damage while arming is not a reboot: frame 3 lost, the boot heartbeat at 7 continues the sequence
    assert run([0, 1, 2, 4, 5, 6, 7, 8], {0, 6}) == (1, 0)
    # a jump without a boot heartbeat is still loss (what else could it be)
    assert run(first + list(range(0, 40)), {0}) == ((0 - 209 - 1) % 256, 0)
    # two senders: one reboots, the other's sequence is its own
    p = FrameParser()
    p.feed(_frames(range(100), {0}, sysid=1) + _frames(range(50), {0}, sysid=2) + _frames(range(5), {0}, sysid=1))
    assert (p.stats.lost, p.stats.reboots) == (0, 1)
    s = LogSummary(source="x", out="y.csv", stats=p.stats)
    assert ", 1 vehicle reboot," in s.line() and s.as_json()["reboots"] == 1


def test_sighup_ends_like_sigterm_with_the_summary(tmp_path, pty):
    csv = tmp_path / "h.csv"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--quiet", "--json-summary")
    veh = FakeVehicle(pty, n_states=10**9, period=0.005)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        wait_for(lambda: n_rows(csv) >= 20, what="20 rows")
        os.kill(p.pid, signal.SIGHUP)
        rc, out, err = finish(p)
    finally:
        veh.stop.set()
        p.kill()
    assert rc == 0
    summ = json.loads(out)
    assert summ["interrupted"] is True and summ["rows"] == n_rows(csv) >= 20
    assert any(ln.startswith("abcdepth log: ") and f"{summ['rows']} rows" in ln for ln in err.splitlines())
    assert "check --baud" not in err


def test_bytes_without_a_frame_for_5_s_suggest_checking_the_baud(tmp_path, pty):
    """What a wrong --baud looks like: bytes keep coming, none of them makes a frame."""
    csv = tmp_path / "b.csv"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--duration", "7", "--json-summary")
    stop = threading.Event()

    def noise():
        rng = random.Random(9)
        while not stop.is_set():
            pty.write(bytes(rng.choice([b for b in range(256) if b not in MARKERS]) for _ in range(48)))
            time.sleep(0.05)

    t = threading.Thread(target=noise, daemon=True)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        t.start()
        rc, out, err = finish(p, timeout=30)
    finally:
        stop.set()
        p.kill()
    assert rc == 0 and json.loads(out)["frames"] == 0
    hints = [ln for ln in err.replace("\r", "\n").splitlines() if "check --baud" in ln]
    assert len(hints) == 1 and "no MAVLink frame" in hints[0] and "(now 9600;" in hints[0]


def test_key_with_an_unsigned_vehicle_warns_and_logs_nothing_and_the_uplink_is_signed(tmp_path, pty):
    from host.telemetry.signing import SignatureCheck

    key = bytes(range(32))
    kf = tmp_path / "k.key"
    kf.write_bytes(key)
    os.chmod(kf, 0o600)
    csv = tmp_path / "w.csv"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--key", str(kf), "--duration", "2.5",
                     "--json-summary")
    veh = FakeVehicle(pty, n_states=10**9, period=0.01)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        rc, out, err = finish(p)
    finally:
        veh.stop.set()
        p.kill()
    assert rc == 0
    summ = json.loads(out)
    assert summ["rows"] == 0 and summ["frames"] > 50 and summ["signing"]["unsigned"] == summ["frames"]
    warn = [ln for ln in err.replace("\r", "\n").splitlines() if "NOT signed" in ln]
    assert len(warn) == 1 and "SIGNING_KEY" in warn[0]
    assert "unsigned refused" in err.splitlines()[-1] and key.hex() not in err
    hbs = [m for m in veh.uplink if m.get_type() == "HEARTBEAT"]
    assert 2 <= len(hbs) <= 4                                    # 1 Hz, signed with the key
    chk = SignatureCheck(key, timestamp=0)
    assert all(chk.check(bytes(m.get_msgbuf()), 255, 190) == "ok" for m in hbs)


def test_sigkill_leaves_only_complete_lines(tmp_path, pty):
    csv, tlog = tmp_path / "k.csv", tmp_path / "k.tlog"
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--tlog", str(tlog), "--quiet")
    veh = FakeVehicle(pty, n_states=10**9, period=0)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        wait_for(lambda: n_rows(csv) >= 400, what="400 rows")
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        veh.stop.set()
        pty.stop.set()
        p.kill()
        p.err_file.close()
    assert p.returncode == -signal.SIGKILL
    # whole lines and records, but (RecordFile's guarantee) the last one may be cut at a page boundary
    _, rows = read_csv(csv, killed=True)
    assert len(rows) >= 400
    assert_rows_match(rows, veh.states[:len(rows)])
    recs = read_tlog(tlog, killed=True)
    assert len(recs) >= 3 * len(rows)


def test_socket_port_goes_away_and_comes_back(tmp_path):
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    csv = tmp_path / "s.csv"
    p = start_logger(tmp_path, "--port", f"socket://127.0.0.1:{port}", "--out", str(csv), "--json-summary")
    vehicles = []
    try:
        srv.settimeout(10)
        conn, _ = srv.accept()
        srv.close()                                # nothing listens now: reconnects are refused
        # pyserial's socket:// drops what came in while it opened (reset_input_buffer): send once it is open
        wait_for(csv.exists, what="the logger to open the port")
        a = FakeVehicle(SocketLink(conn), n_states=20, period=0.005)
        vehicles.append(a)
        a.start()
        assert a.done.wait(10)
        wait_for(lambda: n_rows(csv) >= 20, timeout=30.0, what="the first vehicle's 20 rows")
        a.stop.set()
        a.join()
        conn.close()                               # the port goes away
        wait_for(lambda: "port lost" in err_text(p), timeout=30.0, what="the logger to see the port go")
        srv = socket.create_server(("127.0.0.1", port))
        srv.settimeout(10)
        conn2, _ = srv.accept()                    # the logger came back by itself
        wait_for(lambda: "reopened after" in err_text(p), timeout=30.0, what="the logger to reopen the port")
        b = FakeVehicle(SocketLink(conn2), n_states=20, period=0.005, k0=20, seq0=a.enc.seq)
        vehicles.append(b)
        b.start()
        try:
            wait_for(lambda: n_rows(csv) >= 40, timeout=30.0, what="40 rows")   # reconnect backoff under load
        except AssertionError as exc:
            p.err_file.flush()
            raise AssertionError(f"{exc}; {n_rows(csv)} rows; logger said: "
                                 f"{Path(p.err_file.name).read_text()[-1500:]!r}") from None
        p.send_signal(signal.SIGINT)
        rc, out, err = finish(p)
        conn2.close()
    finally:
        for v in vehicles:
            v.stop.set()
        srv.close()
        p.kill()
    assert rc == 0, err
    summ = json.loads(out)
    assert summ["reconnects"] == 1 and summ["rows"] == 40 and summ["lost"] == 0
    assert "port lost (" in err and "socket disconnected" in err and "reopened after" in err
    header, rows = read_csv(csv)                  # one header, both sessions appended
    assert_rows_match(rows, a.states + b.states)


def test_pty_closed_under_the_logger_survives_until_duration(tmp_path, pty):
    csv = tmp_path / "c.csv"
    t0 = time.monotonic()
    p = start_logger(tmp_path, "--port", pty.name, "--out", str(csv), "--duration", "2.5", "--json-summary")
    veh = FakeVehicle(pty, n_states=10, period=0.005)
    try:
        wait_for(csv.exists, what="the logger to open the port")
        veh.start()
        wait_for(lambda: n_rows(csv) >= 10, what="10 rows")
        veh.stop.set()
        veh.join()
        pty.close()                                # the pty (and its /dev/pts name) disappears
        rc, out, err = finish(p)
    finally:
        p.kill()
    assert rc == 0, err
    assert 2.5 <= time.monotonic() - t0 < 30      # ran its duration, and did not hang (a loaded machine starts it late)
    assert f"{pty.name}: port lost" in err and "reopening every 0.5 s doubling to 5 s" in err
    summ = json.loads(out)
    assert summ["rows"] == 10 and summ["reconnects"] == 0 and not summ["interrupted"]
    _, rows = read_csv(csv)
    assert_rows_match(rows, veh.states)


def test_loop_url_in_process(tmp_path):
    from host.telemetry.link import LogOptions, TelemetryLogger
    from host.telemetry.replay import replay_tlog

    veh = FakeVehicle(None, n_states=0)
    stream = b"".join(veh.period_frames(k) for k in range(12))
    csv, tlog, err = tmp_path / "l.csv", tmp_path / "l.tlog", io.StringIO()
    lg = TelemetryLogger(LogOptions(port="loop://", out=csv, tlog=tlog, duration=0.4, quiet=True), err=err)
    lg.open()
    lg.port.write(stream)          # loop:// gives back what is written to it
    s = lg.run()
    assert s.rows == 12 and s.stats.frames == 12 * 3 + 3 and s.stats.crc_errors == 0
    assert err.getvalue() == ""                                   # --quiet: no status line
    _, rows = read_csv(csv)
    assert_rows_match(rows, veh.states)
    r = replay_tlog(tlog, tmp_path / "r.csv")
    assert r.rows == 12 and (tmp_path / "r.csv").read_bytes() == csv.read_bytes()


def _main(capsys, *argv):
    from host.telemetry.cli import main

    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.err.strip().splitlines()


def test_bad_inputs_one_line_and_no_output(tmp_path, capsys):
    out = tmp_path / "o.csv"
    rc, err = _main(capsys, "log", "--port", str(tmp_path / "no-such-tty"), "--out", str(out))
    assert rc == 2 and len(err) == 1 and err[0].startswith("abcdepth: error: --port ") and "socket://" in err[0]
    assert not out.exists()
    rc, err = _main(capsys, "log", "--port", "nosuchproto://x", "--out", str(out))
    assert rc == 2 and len(err) == 1 and "--port" in err[0] and not out.exists()
    rc, err = _main(capsys, "log", "--port", "loop://", "--out", str(tmp_path / "missing" / "o.csv"))
    assert rc == 2 and len(err) == 1 and "--out" in err[0] and "does not exist" in err[0]
    rc, err = _main(capsys, "log", "--port", "loop://", "--out", str(tmp_path))
    assert rc == 2 and len(err) == 1 and "--out" in err[0] and "directory" in err[0]
    rc, err = _main(capsys, "log", "--port", "loop://", "--out", str(out), "--tlog", str(out))
    assert rc == 2 and "--tlog" in err[0] and not out.exists()
    rc, err = _main(capsys, "log", "--port", "loop://", "--out", str(out), "--setpoint", "nan")
    assert rc == 2 and "--setpoint" in err[0]
    rc, err = _main(capsys, "log", "--replay", str(tmp_path / "none.tlog"), "--out", str(out))
    assert rc == 2 and len(err) == 1 and "--replay" in err[0] and "no such file" in err[0] and not out.exists()
    empty, junk, foreign = tmp_path / "e.tlog", tmp_path / "j.tlog", tmp_path / "f.tlog"
    empty.write_bytes(b"")
    junk.write_bytes(bytes(random.Random(3).randrange(256) for _ in range(20000)))
    foreign.write_bytes(struct.pack(">Q", int(time.time() * 1e6) & ~3)
                        + mavlink2.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3).pack(mavlink2.MAVLink(None, 1, 1)))
    for f, words in ((empty, "empty"), (junk, "no MAVLink frame"), (foreign, "no ABCSTATE")):
        rc, err = _main(capsys, "log", "--replay", str(f), "--out", str(out))
        assert rc == 2 and len(err) == 1 and "--replay" in err[0] and words in err[0], err
        assert not out.exists() and not [x for x in tmp_path.iterdir() if x.name.endswith(".part")]
    rc, err = _main(capsys, "log", "--replay", str(junk), "--out", str(out), "--setpoint", "0.5")
    assert rc == 2 and "--setpoint needs a live link" in err[0]


def test_plot(tmp_path, capsys):
    veh = FakeVehicle(None, n_states=0)
    lines = ["time_s,depth_m,setpoint_m,error_m,pwm_us,mode,s,s_eps,theta_norm_us,d_m_us,host_time_s"]
    for k in range(200):
        veh.period_frames(k)
        t_us, _, v = veh.states[-1]
        vals = dict(zip(STATE, v))
        mode = 2 if 80 <= k < 90 else 1
        lines.append(f"{t_us / 1e6},{vals['depth_m']},{vals['setpoint_m']},{vals['error_m']},{vals['pwm_us']},"
                     f"{mode},{vals['s']},{vals['s_eps']},{vals['theta_norm_us']},{vals['d_m_us']},{k}")
    csv = tmp_path / "p.csv"
    csv.write_text("\n".join(lines) + "\n")
    png = tmp_path / "p.png"
    rc, err = _main(capsys, "plot", str(csv), "--out", str(png), "--deadzone", "1455", "1510")
    assert rc == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert "200 rows" in err[-1]
    (tmp_path / "bad.csv").write_text("time_s,depth_m\n1,2\n")
    rc, err = _main(capsys, "plot", str(tmp_path / "bad.csv"), "--out", str(tmp_path / "b.png"))
    assert rc == 2 and len(err) == 1 and "setpoint_m" in err[0] and not (tmp_path / "b.png").exists()
    rc, err = _main(capsys, "plot", str(csv), "--out", str(png), "--saturation", "1600", "1400")
    assert rc == 2 and "--saturation" in err[0]


def test_against_the_firmware_host_build(tmp_path):
    """The real firmware application (host build, `abcdepth vehicle --pty`) instead of the fake vehicle."""
    pytest.importorskip("host.vehicle")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    veh = subprocess.Popen([sys.executable, "-m", "host.cli", "vehicle", "--pty", "--speed", "4", "--duration", "120"],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    csv, tlog = tmp_path / "fw.csv", tmp_path / "fw.tlog"
    try:
        assert select.select([veh.stdout], [], [], 60)[0], "the simulated vehicle printed no pty"
        name = veh.stdout.readline().strip()
        assert name.startswith("/dev/"), name
        probe_csv = tmp_path / "probe.csv"             # the firmware may still be building: wait for its first frame
        probe = start_logger(tmp_path, "--port", name, "--out", str(probe_csv), "--quiet")
        try:
            wait_for(lambda: n_rows(probe_csv) >= 1, timeout=120, what="the simulated vehicle's first state")
            probe.send_signal(signal.SIGINT)
            assert finish(probe)[0] == 0
        finally:
            probe.kill()
        # until 10 rows, the last at the new set-point (the vehicle's pace varies with the machine's load)
        lg = start_logger(tmp_path, "--port", name, "--out", str(csv), "--tlog", str(tlog), "--setpoint", "0.7",
                          "--quiet", "--json-summary")
        try:
            def at_setpoint():
                if not csv.exists():
                    return False
                cols = last_line(csv).split(",")
                return (n_rows(csv) >= 10 and len(cols) > 2 and cols[2] != "setpoint_m"
                        and abs(float(cols[2]) - 0.7) < 1e-6)
            wait_for(at_setpoint, timeout=120, what="10 rows at the set-point 0.7 m")
            lg.send_signal(signal.SIGINT)
            rc, out, err = finish(lg)
        finally:
            lg.kill()
        r = subprocess.CompletedProcess(lg.args, rc, out, err)
    finally:
        veh.send_signal(signal.SIGINT)
        try:
            veh.wait(10)
        except subprocess.TimeoutExpired:
            veh.kill()
    assert r.returncode == 0, r.stderr
    summ = json.loads(r.stdout)
    assert summ["commands"][0]["result"] == "accepted"
    assert summ["crc_errors"] == summ["bad_frames"] == summ["lost"] == 0
    assert {"HEARTBEAT", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "DEBUG_FLOAT_ARRAY"} <= set(summ["per_type"])
    _, rows = read_csv(csv)
    assert len(rows) == summ["rows"] >= 10
    t = [float(x["time_s"]) for x in rows]
    assert all(b > a for a, b in zip(t, t[1:]))
    for x in rows:
        assert float(x["error_m"]) == pytest.approx(float(x["depth_m"]) - float(x["setpoint_m"]), abs=1e-3)
        assert int(x["mode"]) in (0, 1, 2) and x["armed"] in ("0", "1")
    assert float(rows[-1]["setpoint_m"]) == pytest.approx(0.7) and 900 < float(rows[-1]["pressure_mbar"]) < 1300
    csv2 = tmp_path / "fw2.csv"
    r = subprocess.run([sys.executable, "-m", "host.telemetry", "log", "--replay", str(tlog), "--out", str(csv2)],
                       cwd=ROOT, env=env, capture_output=True, text=True)
    assert r.returncode == 0 and csv2.read_bytes() == csv.read_bytes()


def test_state_rows_name_the_law_and_leave_the_abc_values_empty_for_a_pid():
    from pymavlink.dialects.v20 import common as m

    from codegen import contract
    from host.telemetry.writers import CSV_COLUMNS, StateRows

    rows = StateRows(sysid=1)
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    for law, arr in contract.TELEMETRY_BY_LAW.items():
        vals = [float(i + 1) for i in range(len(arr.fields))] + [0.0] * (58 - len(arr.fields))
        msg = m.MAVLink_debug_float_array_message(1_000_000, arr.name.encode(), arr.array_id, vals)
        msg.pack(mav)
        msg = mav.decode(msg.get_msgbuf())
        row = dict(zip(CSV_COLUMNS, rows.update(msg, 0).strip().split(",")))
        assert row["law"] == law
        assert float(row["depth_m"]) == arr.fields.index("depth_m") + 1
        assert (row["s"] == "") == ("s" not in arr.fields)
    # an array id that does not belong to the name is not a state frame
    bad = m.MAVLink_debug_float_array_message(1, b"PIDSTATE", 1, [0.0] * 58)
    bad.pack(mav)
    assert rows.update(mav.decode(bad.get_msgbuf()), 0) is None


def test_a_write_that_fails_part_way_leaves_only_whole_records(tmp_path, monkeypatch):
    """A full disk in the middle of a line: the part written is cut back off before the error is reported,
    and the readers' whole_lines takes the whole lines of a file a kill cut (RecordFile's guarantee)."""
    from host.telemetry import writers
    from host.telemetry.errors import TelemetryError

    f = writers.RecordFile(tmp_path / "w.csv", "--out", "a,b\n")
    f.write(b"1,2\n")
    real = os.write

    def half_then_full(fd, data):
        if len(data) > 2:
            return real(fd, bytes(data[:2]))               # a short write ...
        raise OSError(28, "No space left on device")      # ... and then the disk is full
    monkeypatch.setattr(writers.os, "write", half_then_full)
    with pytest.raises(TelemetryError, match="write failed"):
        f.write(b"3,4\n")
    monkeypatch.undo()
    f.close()
    assert (tmp_path / "w.csv").read_bytes() == b"a,b\n1,2\n"
    assert writers.whole_lines("a,b\n1,2\n3,") == "a,b\n1,2\n" and writers.whole_lines("a,b\n") == "a,b\n"
    assert writers.whole_lines("a,") == ""
