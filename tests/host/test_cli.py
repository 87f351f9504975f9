"""The CLI: sim with CSV/plot/JSON, and refusals."""
import json
import subprocess
import sys

import numpy as np


def run(*args):
    return subprocess.run([sys.executable, "-m", "host.cli", *args], capture_output=True, text=True)


def test_sim_json_csv_plot(tmp_path):
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    r = run("sim", "--controller", "pid", "--setpoint", "0:0.5,5:0.6", "--duration", "20",
            "--out", str(csv), "--plot", str(png), "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert {"rmse_m", "ia_m", "last20s_max_abs_error_m", "pwm_min_us"} <= set(m)
    header = csv.read_text().splitlines()[0].split(",")
    assert {"time_s", "depth_m", "setpoint_m", "error_m", "s", "s_eps", "u_us", "pwm_us"} <= set(header)
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (400, len(header))
    assert data[0, header.index("setpoint_m")] == 0.5 and data[-1, header.index("setpoint_m")] == 0.6
    assert png.stat().st_size > 10_000


def test_same_seed_same_run(tmp_path):
    outs = []
    for i in range(2):
        p = tmp_path / f"r{i}.csv"
        assert run("sim", "--duration", "10", "--out", str(p)).returncode == 0
        outs.append(p.read_bytes())
    assert outs[0] == outs[1]


def test_bad_setpoint_and_missing_profile():
    r = run("sim", "--setpoint", "0:abc")
    assert r.returncode == 2 and "--setpoint" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("sim", "--profile", "nosuch")
    assert r.returncode == 2 and "nosuch" in r.stderr and "paper" in r.stderr
