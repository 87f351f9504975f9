"""End to end through a real pty: `abcdepth vehicle --pty` (the whole firmware, host build, on the plant)
and `abcdepth log` in separate processes, for a simulated E1; then a set-point from the logger."""
import csv
import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_vehicle_and_logger_over_a_pty(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    sim_csv = tmp_path / "sim.csv"
    veh = subprocess.Popen([sys.executable, "-m", "host.cli", "vehicle", "--pty", "--initial-depth", "0.5",
                            "--setpoint", "0.65", "--speed", "8", "--duration", "140", "--out", str(sim_csv)],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert select.select([veh.stdout], [], [], 120)[0], "the vehicle printed no pty name"
        name = veh.stdout.readline().strip()
        assert name.startswith("/dev/")

        def log(out, *extra, duration="4"):
            r = subprocess.run([sys.executable, "-m", "host.cli", "log", "--port", name, "--out", str(out),
                                "--duration", duration, "--quiet", "--json-summary", *extra],
                               cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
            return json.loads(r.stdout)

        a = log(tmp_path / "e1.csv")
        b = log(tmp_path / "sp.csv", "--setpoint", "0.9", duration="8")
    finally:
        out, err = veh.communicate(timeout=120)
    assert veh.returncode == 0, err[-2000:]
    assert a["crc_errors"] == 0 and a["lost"] == 0 and b["commands"][0]["result"] == "accepted"

    sim = rows(sim_csv)
    sim_t = [float(r["time_s"]) for r in sim]
    e1 = [r for r in rows(tmp_path / "e1.csv") if r["mode"] == "1" and float(r["time_s"]) >= sim_t[0]]
    assert len(e1) >= 20
    # each ABCSTATE depth is the sample of the controller's last step: the simulator's, to float32
    for r in e1:
        t = float(r["time_s"])
        i = max(k for k, ts in enumerate(sim_t) if ts <= t + 1e-9)
        assert abs(float(r["depth_m"]) - float(sim[i]["depth_meas_m"])) <= 2e-6, (t, r["depth_m"], sim[i])
        assert abs(float(r["setpoint_m"]) - float(sim[i]["setpoint_m"])) <= 2e-6
    assert all(abs(float(r["setpoint_m"]) - 0.65) < 1e-6 for r in e1)

    # the set-point sent from the logger moved the vehicle: from about 0.65 towards 0.9
    sp = rows(tmp_path / "sp.csv")
    assert abs(float(sp[-1]["setpoint_m"]) - 0.9) < 1e-6
    t_cmd = min(float(r["time_s"]) for r in sp if abs(float(r["setpoint_m"]) - 0.9) < 1e-6)
    before = [float(r["depth_true_m"]) for r in sim if float(r["time_s"]) < t_cmd]
    after = [float(r["depth_true_m"]) for r in sim if float(r["time_s"]) > t_cmd + 20]
    assert abs(before[-1] - 0.65) < 0.05
    assert after and max(after) > 0.85
