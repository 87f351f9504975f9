"""Real ground-station software against `abcdepth vehicle --pty` (the whole firmware, host build, in its own
process): MAVProxy from the registry, headless, driven through its stdin (each command once MAVProxy showed the
answer to the one before); and a pymavlink script that
sends QGroundControl's start-up requests in its order, unsigned and through signing."""
import hashlib
import json
import os
import re
import select
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from codegen.contract import PARAMS
from codegen.profile import load_profile
from codegen.telemetry import n_params

ROOT = Path(__file__).resolve().parents[2]
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))


class Vehicle:
    def __init__(self, tmp_path, *extra):
        self.p = subprocess.Popen([sys.executable, "-m", "host.cli", "vehicle", "--pty", "--duration", "400", *extra],
                                  cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert select.select([self.p.stdout], [], [], 180)[0], "the vehicle printed no pty name"
        self.name = self.p.stdout.readline().strip()
        assert self.name.startswith("/dev/")

    def stop(self):
        self.p.send_signal(2)
        try:
            return self.p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.communicate()


class MavProxy:
    """MAVProxy headless on `port`, driven through its stdin: each command is sent once MAVProxy has shown what
    the one before it was waiting for (a line of its output), never after a guessed number of seconds; `cmds`:
    commands run at its start (before it talks to the vehicle)."""

    def __init__(self, port, tmp_path, cmds=()):
        self.p = subprocess.Popen([sys.executable, "-u", MAVPROXY, f"--master={port}", "--nowait",
                                   f"--state-basedir={tmp_path}", "--cmd=" + "; ".join(["set moddebug 0", *cmds])],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  env=ENV, cwd=tmp_path, bufsize=1)
        self.out, self._lock = "", threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.p.stdout:
            with self._lock:
                self.out += line

    def wait(self, pattern, since=0, timeout=90.0):
        """Until `pattern` (a regex) shows in the output after position `since`; returns the output's end."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self._lock:
                if re.search(pattern, self.out[since:], re.M):
                    return len(self.out)
            if self.p.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy did not show {pattern!r}; its output:\n{self.out[-3000:]}")

    def send(self, command, until=None, timeout=90.0):
        """Send `command`; with `until`, wait for that pattern in what MAVProxy prints after it."""
        with self._lock:
            since = len(self.out)
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()
        if until is not None:
            self.wait(until, since, timeout)

    def show_until(self, name, value, timeout=90.0):
        """`param show NAME` again until it shows `value` (MAVProxy prints its copy, updated when the vehicle's
        PARAM_VALUE comes back)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            self.send(f"param show {name}", until=rf"^(?:\S+> )*{name}\s+\S+\s*$")
            got = shown(self.out, name)
            if got is not None and got == pytest.approx(value, rel=1e-6):
                return
            time.sleep(0.2)
        raise AssertionError(f"MAVProxy never showed {name} = {value}; its output:\n{self.out[-3000:]}")

    def close(self, timeout=60):
        self.send("exit")
        self.p.stdin.close()
        try:
            self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        self._reader.join(timeout=10)
        return self.out


def shown(out, name):
    """The value `param show NAME` printed last (MAVProxy prints the float32 value in full)."""
    values = re.findall(r"^(?:\S+> )*" + name + r"\s+(-?[0-9.eE+-]+)\s*$", out, re.M)
    return float(values[-1]) if values else None


def mavproxy_session(tmp_path, signed: bool) -> None:
    """MAVProxy against the vehicle: every parameter, a gain set (in effect) and refused beyond its box, the
    modes by name, arm/disarm, the empty lists; `signed`: the vehicle holds a key and MAVProxy signs with
    its own `signing key` (key = SHA-256 of the passphrase, MAVProxy's rule)."""
    pfile = tmp_path / "params.bin"
    prof = load_profile()
    n = n_params(prof)
    gain = next(iter(getattr(prof, "tunable", ()) or ()), None)   # the first tunable gain, if the law has one
    extra, cmds = [], []
    if signed:
        passphrase = "abc-depth-mavproxy-test"   # one word: MAVProxy takes the first argument
        kf = tmp_path / "fleet.key"
        fd = os.open(kf, os.O_WRONLY | os.O_CREAT, 0o600)
        os.write(fd, hashlib.sha256(passphrase.encode()).digest())
        os.close(fd)
        extra, cmds = ["--key", str(kf)], [f"signing key {passphrase}"]
    veh = Vehicle(tmp_path, "--param-file", str(pfile), "--speed", "2", *extra)   # vehicle time at 2x the wall's
    mp = None
    try:
        # each step waits for MAVProxy to show the answer (the download takes 6.5 s of vehicle time at the
        # radio's pace, signed 9.9 s; a refused set shows after MAVProxy's retries): no step guesses a time
        mp = MavProxy(veh.name, tmp_path, cmds=cmds)
        mp.wait(r"online system 1")
        mp.send("param fetch", until=rf"Received {n} parameters")
        mp.send("param show GATE*", until=r"GATE_NOISE_M\s+\S+")
        mp.send("param set GATE_NOISE_M 0.003")
        mp.show_until("GATE_NOISE_M", 0.003)
        mp.send("param set GATE_NOISE_M 5", until=r"Failed to set GATE_NOISE_M to 5")
        if gain is not None:
            mid = float(f"{(gain.default + gain.hi) / 2:.6g}")
            mp.send(f"param set {gain.param} {mid:.6g}")
            mp.show_until(gain.param, mid)
            mp.send(f"param set {gain.param} {gain.hi * 3:.6g}", until=rf"Failed to set {gain.param}")
        mp.send("mode MANUAL", until=r"Mode MANUAL")
        mp.send("mode ALT_HOLD", until=r"Mode ALT_HOLD")
        mp.send("disarm", until=r"DISARMED")
        mp.send("arm throttle", until=r"(?<!DIS)ARMED")
        mp.send("wp list", until=r"Requesting 0 waypoints")
        mp.send("fence list", until=r"Requesting 0 fence items")
        mp.send("rally list", until=r"Requesting 0 rally items")
        mp.send("status", until=r"Counters:")
    finally:
        out = mp.close() if mp is not None else ""
        _, err = veh.stop()
    assert f"Received {n} parameters" in out, out[-3000:] + err[-1000:]
    assert shown(out, "GATE_NOISE_M") == pytest.approx(0.003, rel=1e-6), out[-3000:]
    assert "Failed to set GATE_NOISE_M to 5" in out            # out of range: the old value came back
    if gain is not None:                                         # a gain: in effect (its PARAM_VALUE), its box enforced
        assert shown(out, gain.param) == pytest.approx(float(f"{(gain.default + gain.hi) / 2:.6g}"), rel=1e-6), out[-3000:]
        assert f"Failed to set {gain.param}" in out
    assert "Mode MANUAL" in out and "MANUAL>" in out and out.index("Mode MANUAL") < out.rindex("Mode ALT_HOLD")
    assert "DISARMED" in out and out.rindex("ARMED") > out.index("DISARMED")
    assert "Requesting 0 waypoints" in out and "Requesting 0 fence items" in out and "Requesting 0 rally items" in out
    assert "fence breach" not in out and "FTP: request timed out" not in out
    if signed:   # nothing it sent was refused: every command was signed with the vehicle's key
        refused = re.search(r"uplink commands refused: (.*)", err)
        assert refused is None or not re.search(r"[1-9]\d* (?:unsigned|bad signature)", refused.group(1)), err[-2000:]
        return
    # the set value was stored: a new vehicle on the same file reads it back (a power cycle)
    veh = Vehicle(tmp_path, "--param-file", str(pfile))
    try:
        m = mavutil.mavlink_connection(veh.name, source_system=255, source_component=190)
        assert m.wait_heartbeat(timeout=30)
        m.mav.param_request_read_send(1, 1, b"GATE_NOISE_M", -1)
        v = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=10)
        assert v is not None and abs(v.param_value - 0.003) < 1e-7
        m.close()
    finally:
        veh.stop()


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install 'abc-depth[test]')")
def test_mavproxy_params_modes_arming_missions(tmp_path):
    mavproxy_session(tmp_path, signed=False)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install 'abc-depth[test]')")
def test_mavproxy_signed(tmp_path):
    mavproxy_session(tmp_path, signed=True)


def qgc_startup(port, key=None):
    """tests/telemetry/qgc_startup.py in its own process (MAVLink 2 dialect, as QGroundControl speaks it)."""
    args = [sys.executable, str(Path(__file__).with_name("qgc_startup.py")), port, str(n_params(load_profile()))]
    if key is not None:
        args.append(key.hex())
    r = subprocess.run(args, capture_output=True, text=True, timeout=300, env=dict(ENV, MAVLINK20="1"))
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_qgroundcontrol_startup_sequence(tmp_path):
    veh = Vehicle(tmp_path, "--speed", "2")   # vehicle time at twice the wall clock: the same steps, sooner
    try:
        t = qgc_startup(veh.name)
    finally:
        veh.stop()
    assert t["params"] - t["protocol_version"] < 10.0    # every parameter in 10 s of the vehicle's time


def test_qgroundcontrol_startup_sequence_signed(tmp_path):
    key = hashlib.sha256(b"abc-depth ground station test").digest()
    kf = tmp_path / "fleet.key"
    fd = os.open(kf, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, key)
    os.close(fd)
    veh = Vehicle(tmp_path, "--key", str(kf), "--speed", "2")
    try:
        qgc_startup(veh.name, key=key)
        # a ground station without the key gets nothing answered (this process's pymavlink speaks MAVLink 1 until
        # it hears MAVLink 2: refused as MAVLink 1 or as unsigned)
        m = mavutil.mavlink_connection(veh.name, source_system=255, source_component=190)
        m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        m.mav.param_request_list_send(1, 1)
        assert m.recv_match(type=["COMMAND_ACK", "PARAM_VALUE", "AUTOPILOT_VERSION"], blocking=True, timeout=3) is None
        m.close()
    finally:
        _, err = veh.stop()
    refused = re.search(r"uplink commands refused: (.*)", err)
    assert refused and sum(int(k) for k in re.findall(r"(\d+) (?:unsigned|MAVLink 1)", refused.group(1))) >= 2, err[-2000:]


def test_param_file_refusals_are_one_line(tmp_path):
    bad = tmp_path / "short.bin"
    bad.write_bytes(b"\0" * 100)
    for arg, what in ((str(tmp_path / "no" / "such" / "p.bin"), "does not exist"), (str(bad), "100 bytes"),
                      (str(tmp_path), "is a directory")):
        r = subprocess.run([sys.executable, "-m", "host.cli", "vehicle", "--pty", "--param-file", arg, "--duration", "1"],
                           cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--param-file" in r.stderr and what in r.stderr, r.stderr
    assert bad.read_bytes() == b"\0" * 100       # nothing written
