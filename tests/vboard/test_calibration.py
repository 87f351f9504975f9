"""Issue 16 on the virtual board: the cross-built image (calib.c on the emulated STM32F429) plays the
calibration table over its emulated USART1, driven by `abcdepth calibrate --port` through a pty; a
partial run (the start hold and the first stair, then Ctrl-C: the abort command), as a full run takes
about 45 s of wall time at the board's ~3.5x real time (docs/calibration.md)."""
import csv
import re
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from codegen import calibration as cal
from codegen.profile import load_profile

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))


def test_calibration_plays_on_the_virtual_board(elf, tmp_path):
    prof = load_profile()
    table = cal.table(prof)
    first_stair = next(u for _, u in table if u != cal.HOLD_US)
    veh = subprocess.Popen([sys.executable, "-m", "host.cli", "vehicle", "--board", "elf", "--elf", str(elf), "--pty",
                            "--initial-depth", "1.75", "--setpoint", "1.75", "--speed", "40", "--duration", "80",
                            "--out", str(tmp_path / "vehicle.csv")],
                           cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert select.select([veh.stdout], [], [], 120)[0], "the vehicle printed no pty name"
        name = veh.stdout.readline().strip()
        p = subprocess.Popen([sys.executable, "-m", "host.cli", "calibrate", "--port", name, "--speed", "3",
                              "--out", str(tmp_path / "cal")], cwd=ROOT, env=ENV, stderr=subprocess.PIPE, text=True)
        err, t_end = "", time.monotonic() + 90
        while "CAL: start" not in err and time.monotonic() < t_end and p.poll() is None:
            if select.select([p.stderr], [], [], 1)[0]:
                err += p.stderr.readline()
        assert "CAL: start" in err, err
        # wait (an event, not a computed time) until the calibration's progress line reports an entry past
        # the start hold and the first stair: the board's speed depends on the machine and its load
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and p.poll() is None:
            if not select.select([p.stderr], [], [], 1)[0]:
                continue
            line = p.stderr.readline()
            err += line
            m = re.search(r"entry\s+(\d+)/", line)
            if m and int(m.group(1)) >= 3:
                break
        p.send_signal(signal.SIGINT)
        err += p.stderr.read()
        p.wait(timeout=60)
    finally:
        veh.send_signal(signal.SIGINT)
        try:
            veh.wait(timeout=20)
        except subprocess.TimeoutExpired:
            veh.kill()
    assert p.returncode == 2 and "CAL: abort: abort command" in err, err
    with open(tmp_path / "cal" / "record.csv") as f:
        rec = [(float(r["time_s"]), float(r["pwm_us"])) for r in csv.DictReader(f)]
    n_hold = round(table[0][0] * 1e-3 * prof.rate_hz)
    stair = [pwm for t, pwm in rec[n_hold:n_hold + round(table[1][0] * 1e-3 * prof.rate_hz)]]
    print(f"virtual board: {len(rec)} record samples ({rec[-1][0]:.1f} s of the procedure) before the abort")
    assert len(rec) >= n_hold + len(stair) and len(stair) >= 55
    assert all(pwm == round(prof.neutral_us) + first_stair for pwm in stair), stair   # the first stair, open loop
    lo, hi = cal.band(prof)
    with open(tmp_path / "vehicle.csv") as f:
        rows = [r for r in csv.DictReader(f) if "" not in r.values() and None not in r.values()]
    assert rows and all(round(prof.neutral_us) + lo <= float(r["pwm_us"]) <= round(prof.neutral_us) + hi for r in rows)
