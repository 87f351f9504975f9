"""`abcdepth board --pty` and `abcdepth pil --port` end to end: real processes, real ptys, a relay that
damages the link; the flight image's telemetry read with pyserial + pymavlink."""
import json
import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "host.cli"]


class Board:
    """`abcdepth board --elf ELF --pty ...` as a process; `name` is the pty it printed."""

    def __init__(self, elf, *extra):
        self.p = subprocess.Popen(CLI + ["board", "--elf", str(elf), "--pty", *extra], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        r, _, _ = select.select([self.p.stdout], [], [], 120)      # the line, or the process's end
        self.name = self.p.stdout.readline().strip() if r else ""
        assert self.name.startswith("/dev/"), f"no pty line: {self.name!r} {self.p.stderr.read() if self.p.poll() is not None else ''}"

    def stop(self) -> str:
        self.p.terminate()
        _, err = self.p.communicate(timeout=60)
        return err


class Relay(threading.Thread):
    """A second pty in front of the board's: bytes forwarded both ways, with byte number `drop[d]` of
    direction d (0: PC -> board, 1: board -> PC) dropped, `corrupt[d]` changed, and nothing forwarded
    after `cut` bytes in either direction (a link that stops)."""

    def __init__(self, board_pty, drop=(None, None), corrupt=(None, None), cut=None):
        super().__init__(daemon=True)
        self.b = os.open(board_pty, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.b)
        self.m, self.s = os.openpty()
        tty.setraw(self.s)
        self.name = os.ttyname(self.s)
        self.drop, self.corrupt, self.cut = drop, corrupt, cut
        self.count = [0, 0]
        self.dropped = [0, 0]
        self.corrupted = [0, 0]
        self.halt = False

    def run(self):
        src = {self.m: (0, self.b), self.b: (1, self.m)}
        while not self.halt:
            r, _, _ = select.select(list(src), [], [], 0.1)
            for fd in r:
                d, dst = src[fd]
                try:
                    data = bytearray(os.read(fd, 4096))
                except OSError:
                    return
                out = bytearray()
                for byte in data:
                    i = self.count[d]
                    self.count[d] += 1
                    if self.cut is not None and i >= self.cut:
                        continue
                    if i == self.drop[d]:
                        self.dropped[d] += 1
                        continue
                    if i == self.corrupt[d]:
                        byte ^= 0x5A
                        self.corrupted[d] += 1
                    out.append(byte)
                if out:
                    os.write(dst, bytes(out))

    def close(self):
        self.halt = True
        self.join(5)
        for fd in (self.b, self.m, self.s):
            os.close(fd)


@pytest.fixture(scope="module")
def pil_images():
    from codegen.profile import load_profile
    from host.pil.serial_build import build_serial_image

    return {name: build_serial_image(load_profile(name)).elf for name in ("paper", "pid")}


def _pil(port, *args, timeout=3600):
    return subprocess.run(CLI + ["pil", "--port", port, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("profile", ["paper", "pid"])
def test_pil_20000_steps_through_a_relay_that_drops_and_corrupts_a_byte(pil_images, profile, tmp_path):
    """20,000 steps, 0 LSB, cycles reported; one byte dropped each way and one changed each way in the
    middle of the run: the run completes and says what it resent."""
    b = Board(pil_images[profile], "--speed", "0")
    relay = Relay(b.name, drop=(60_000, 70_000), corrupt=(90_000, 100_000))
    relay.start()
    try:
        p = _pil(relay.name, "--profile", profile, "--steps", "20000", "--json", "--out", str(tmp_path))
    finally:
        relay.close()
        b.stop()
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["complete"] and doc["steps"] == 20000 and doc["max_lsb_diff"] == 0
    assert relay.dropped == [1, 1] and relay.corrupted == [1, 1]
    assert doc["link"]["resent"] >= 2 and doc["link"]["bad_frames"] >= 1
    assert "resent" in p.stderr and "0 LSB difference" in p.stderr
    cyc = doc["cycles_per_step"]
    assert 0 < cyc["min"] <= cyc["median"] <= cyc["max"] < 10_000
    assert doc["state_checks"] >= 20000 // 14 and doc["full_reads"] >= doc["state_checks"] // 50
    assert (tmp_path / "pil_cycles.png").stat().st_size > 1000
    assert json.loads((tmp_path / "pil.json").read_text())["steps"] == 20000


def test_pil_refuses_another_profile_and_the_flight_image(pil_images, elf):
    b = Board(pil_images["paper"], "--speed", "0")
    try:
        p = _pil(b.name, "--profile", "pid", "--steps", "100")
    finally:
        b.stop()
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert "another build" in lines[-1] and "make pil-image PROFILE=pid" in lines[-1]
    b = Board(elf)
    try:
        p = _pil(b.name, "--steps", "100", "--give-up", "30")
    finally:
        b.stop()
    assert p.returncode == 2
    assert "flight image" in p.stderr.strip().splitlines()[-1]


def test_pil_link_that_stops_keeps_the_partial_results(pil_images, tmp_path):
    b = Board(pil_images["paper"], "--speed", "0")
    relay = Relay(b.name, cut=20_000)
    relay.start()
    try:
        p = _pil(relay.name, "--steps", "20000", "--timeout", "0.5", "--give-up", "3", "--out", str(tmp_path))
    finally:
        relay.close()
        b.stop()
    assert p.returncode == 2
    line = p.stderr.strip().splitlines()[-1]
    assert "link stopped" in line and str(tmp_path / "pil.json") in line
    doc = json.loads((tmp_path / "pil.json").read_text())
    assert not doc["complete"] and "stopped" in doc and 0 < doc["steps"] < 20000
    assert f"({doc['steps']} steps)" in line


def test_board_pty_serves_the_flight_image_telemetry_to_pyserial(elf):
    """The unchanged flight ELF behind `board --pty`: pyserial opens the pty and pymavlink reads HEARTBEATs
    from the profile's system id and the depth in SCALED_PRESSURE."""
    import serial
    from pymavlink.dialects.v20 import common

    from codegen.profile import load_profile

    sysid = load_profile("paper").telemetry["system_id"]
    b = Board(elf)
    seen = {}
    try:
        s = serial.Serial(b.name, 9600, timeout=0.2)
        mav = common.MAVLink(None)
        mav.robust_parsing = True
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end and not {"HEARTBEAT", "SCALED_PRESSURE"} <= set(seen):
            for m in mav.parse_buffer(s.read(256)) or []:
                if m.get_srcSystem() == sysid:
                    seen.setdefault(m.get_type(), m)
        s.close()
    finally:
        err = b.stop()
    assert "HEARTBEAT" in seen and "SCALED_PRESSURE" in seen, (list(seen), err)
    assert mav.total_receive_errors == 0
    assert "B sent" in err
