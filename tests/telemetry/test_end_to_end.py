"""End to end through a real pty: `abcdepth vehicle --pty` (the whole firmware, host build, on the plant)
and `abcdepth log` in separate processes, for a simulated E1; then a set-point from the logger."""
import csv
import io
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def whole_rows(path):
    """The rows of a CSV a running logger is writing: whole lines only."""
    text = Path(path).read_text()
    return list(csv.DictReader(io.StringIO(text[:text.rfind("\n") + 1])))


def span(rs, mode=None, setpoint=None):
    """Seconds of the vehicle's time the rows in `mode` (or at `setpoint`) cover."""
    t = [float(r["time_s"]) for r in rs if (mode is None or r["mode"] == mode)
         and (setpoint is None or abs(float(r["setpoint_m"]) - setpoint) < 1e-6)]
    return t[-1] - t[0] if t else 0.0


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

        def log(out, done, *extra, timeout=120):
            """The logger until its CSV shows `done` (whole rows; the vehicle's speed varies with the machine's
            load, so no wall-clock duration), then Ctrl-C; its JSON summary."""
            p = subprocess.Popen([sys.executable, "-m", "host.cli", "log", "--port", name, "--out", str(out),
                                  "--quiet", "--json-summary", *extra], cwd=ROOT, env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            t_end = time.monotonic() + timeout
            try:
                while time.monotonic() < t_end and p.poll() is None:
                    if out.exists() and done(whole_rows(out)):
                        break
                    time.sleep(0.05)
                p.send_signal(signal.SIGINT)
                stdout, stderr = p.communicate(timeout=60)
            finally:
                if p.poll() is None:
                    p.kill()
            assert p.returncode == 0 and done(rows(out)), stderr[-2000:]
            return json.loads(stdout)

        # 30 s of the vehicle's time in depth control, then a set-point and 30 s more
        a = log(tmp_path / "e1.csv", lambda r: span(r, mode="1") >= 30.0)
        b = log(tmp_path / "sp.csv", lambda r: span(r, setpoint=0.9) >= 30.0, "--setpoint", "0.9")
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
