"""Issue 28: the calibration fit under a periodic disturbance and drifting thrust slopes, its 95 % intervals,
the same fit from a recorded run (CSV and .tlog), and the bad inputs refused in one line with nothing written."""
import json
import math

import numpy as np
import pytest

from codegen import calibration as cal
from codegen.profile import load_profile
from host.calibrate import fit as fitmod
from host.calibrate.api import calibrate_log, calibrate_plant, disturbed_distribution, errors, read_log
from host.calibrate.procedure import Record, run_procedure
from host.cli import main
from host.plant import PLANT_DIR, Plant, load_plant
from host.sweep.runmetrics import feasibility

PROFILE = load_profile("paper")


def disturbed(name="paper_vehicle", **env_thr):
    """A bundled plant with the issue's conditions: a periodic disturbance and slopes that vary."""
    p = load_plant(name)
    return p.with_changes(environment={"disturbance_n": 0.4, "disturbance_period_s": 30.0, "seed": 3},
                          thruster={"gain_variation": 0.12, "gain_variation_period_s": 90.0}, **env_thr)


@pytest.fixture(scope="module")
def run():
    plant = disturbed()
    return plant, calibrate_plant(PROFILE, plant)


def _truth(plant):
    return {"u_l": plant.u_l, "u_r": plant.u_r, "g_l": plant.g_l, "g_r": plant.g_r}


def _check(res, plant):
    e = errors(res.fit, plant)
    assert abs(e["u_l"]) <= 2.0 and abs(e["u_r"]) <= 2.0, e
    assert abs(e["g_l"]) <= 8.0 and abs(e["g_r"]) <= 8.0, e          # of the plant's mean (nominal) slope
    for n, v in _truth(plant).items():
        lo, hi = res.fit.ci[n]
        assert lo <= v <= hi, (n, v, res.fit.ci[n])
    return e


def test_the_fit_holds_under_a_periodic_disturbance_and_drifting_slopes(run):
    plant, res = run
    _check(res, plant)
    d = res.fit.disturbance
    assert d["period_s"] == pytest.approx(30.0, rel=0.05), d
    assert d["amplitude_n"] == pytest.approx(0.4, rel=0.25), d
    assert res.record.duration_s <= 180.0


def test_without_the_disturbance_term_the_same_run_misses(run, monkeypatch):
    """The periodic term is what holds the fit: the same record without it misses a target."""
    plant, res = run
    monkeypatch.setattr(fitmod, "PERIODIC", False)
    monkeypatch.setattr(fitmod, "BIAS_PERIOD_S", 25.0)     # the old slow-cosine disturbance model instead
    r = res.record
    f = fitmod.fit_record(r.t, r.depth, r.u, plant.mass + plant.added_mass, cal.band(PROFILE),
                          (PROFILE.u_l, PROFILE.u_r), plant.tau, intervals=False)
    e = errors(f, plant)
    assert abs(e["u_l"]) > 2.0 or abs(e["u_r"]) > 2.0 or abs(e["g_l"]) > 8.0 or abs(e["g_r"]) > 8.0, e


def test_intervals_are_the_jackknife_over_segments_plus_the_unseen_drift(run):
    plant, res = run
    f = res.fit
    jack = f.series["jackknife"]
    K = len(jack)
    assert K == fitmod.JACK_BLOCKS
    for n in ("u_l", "u_r", "B", "d_l"):        # no drift part: the jackknife's t interval
        x = np.array([j[n] for j in jack])
        sd = math.sqrt((K - 1) / K * np.sum((x - x.mean()) ** 2))
        assert sd > 0, n
        half = fitmod.JACK_T95[K] * sd
        assert f.ci[n] == pytest.approx((f.value(n) - half, f.value(n) + half), rel=1e-9, abs=1e-12), n
    for n in ("g_l", "g_r"):                     # a slope's interval is wider than its jackknife part
        x = np.array([j[n] for j in jack])
        sd = math.sqrt((K - 1) / K * np.sum((x - x.mean()) ** 2))
        assert f.ci[n][1] - f.value(n) > fitmod.JACK_T95[K] * sd, n
    # each refit left a different segment out: they differ from each other
    assert len({round(j["u_r"], 9) for j in jack}) > K // 2


@pytest.mark.parametrize("seed", [99, 4711])
def test_drawn_plants_with_other_disturbance_periods(seed):
    """Plants the method was not developed on: faster disturbances (8-20 s), faster slope variation
    (40-90 s), from a seed never run while tuning; the first one of each seed that can hold depth
    and has a disturbance of at least 0.25 N."""
    dist = disturbed_distribution(0.5, (8.0, 20.0), 0.15, (40.0, 90.0))
    i = 0
    while True:
        p = dist.plant(seed, i)
        if feasibility(p, cal.band(PROFILE))[0] == "feasible" and p.dist >= 0.25:
            break
        i += 1
    res = calibrate_plant(PROFILE, p)
    _check(res, p)


def test_a_slope_interval_holds_the_slopes_mean_over_the_run_too(run):
    plant, res = run
    pl = Plant(plant)
    s = np.array([pl.slopes(t) for t in res.record.t])
    for k, n in ((0, "g_l"), (1, "g_r")):
        lo, hi = res.fit.ci[n]
        assert lo <= s[:, k].mean() <= hi, n


# ---- the same fit from a recorded run ----------------------------------------------------------------
def _rounded(rec: Record) -> Record:
    """The record as the firmware sends it: PWM in whole µs, depth in 10 µm units."""
    return Record(rec.t.copy(), np.round(rec.depth * 1e5) / 1e5, np.round(rec.pwm), rec.neutral_us)


def _write_tlog(path, rec: Record, texts=("CAL: done, 34/34, 129 s, 0 recoveries",), end=True, per_frame=20):
    """The firmware's CALREC frames (codegen/calibration.py's layout and encoding) for `rec` in a .tlog."""
    from pymavlink.dialects.v20 import common as m

    from host.telemetry.writers import tlog_record

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    depth_q = [int(round(z * 1e6)) for z in rec.depth]
    q = int(round(depth_q[0] / cal.RECORD_DEPTH_UM))
    out, us = bytearray(), 1_700_000_000_000_000
    n = len(rec.t)
    period = int(round((rec.t[1] - rec.t[0]) * 1e6))
    for s0 in range(0, n, per_frame):
        k = min(per_frame, n - s0)
        last = s0 + k >= n
        if last and not end:
            break
        words, q2 = cal.record_words_encode(q, depth_q[s0:s0 + k], [int(p) for p in rec.pwm[s0:s0 + k]])
        state = 5 + cal.RECORD_STATE_FLAGS * (cal.RECORD_FLAG_ENDED if last else 0)
        data = [float(s0), float(k), float(q), float(state), float(period)] + [float(w) for w in words]
        data += [0.0] * (58 - len(data))
        msg = m.MAVLink_debug_float_array_message(us, b"CALREC", cal.RECORD_ARRAY_ID, data)
        out += tlog_record(us, msg.pack(mav))
        q = q2
        us += period * k
    for tx in texts:
        out += tlog_record(us, m.MAVLink_statustext_message(6, tx.encode(), 0, 0).pack(mav))
    path.write_bytes(bytes(out))


def _fit_json(capsys, *argv):
    rc = main(["calibrate", *argv, "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return json.loads(cap.out)


def test_from_a_csv_and_a_tlog_the_same_fit_and_the_same_intervals(tmp_path, capsys, run):
    plant, res = run
    rec = _rounded(res.record)
    rec.write_csv(tmp_path / "rec.csv")
    _write_tlog(tmp_path / "rec.tlog", rec)
    base = tmp_path / "plant.toml"
    from host.sweep.dist import plant_toml
    base.write_text(plant_toml(plant.raw))
    a = _fit_json(capsys, "--from-log", str(tmp_path / "rec.csv"), "--plant", str(base), "--out", str(tmp_path / "a"))
    b = _fit_json(capsys, "--from-log", str(tmp_path / "rec.tlog"), "--plant", str(base), "--out", str(tmp_path / "b"))
    # the .tlog decodes to the CSV's record (the same samples; the depth's last bit may differ)
    assert b["deadzone_us"] == pytest.approx(a["deadzone_us"], abs=1e-3)
    assert b["gain_n_per_us"] == pytest.approx(a["gain_n_per_us"], rel=1e-4)
    for k in range(2):
        assert b["ci95"]["deadzone_us"][k] == pytest.approx(a["ci95"]["deadzone_us"][k], abs=1e-2)
        assert b["ci95"]["gain_n_per_us"][k] == pytest.approx(a["ci95"]["gain_n_per_us"][k], rel=1e-3)
    # and the recorded run (integer PWM, 10 µm depth) fits as the run itself did
    f = res.fit
    assert a["deadzone_us"] == pytest.approx([f.u_l, f.u_r], abs=0.1)
    assert a["gain_n_per_us"] == pytest.approx([f.g_l, f.g_r], rel=0.01)
    for k, n in ((0, "u_l"), (1, "u_r")):
        assert a["ci95"]["deadzone_us"][k] == pytest.approx(list(f.ci[n]), abs=0.25)
        lo, hi = a["ci95"]["deadzone_us"][k]
        assert lo <= _truth(plant)[n] <= hi
    assert "jackknife" in a["ci95"]["method"]
    assert (tmp_path / "b" / "plant.toml").exists() and (tmp_path / "b" / "report.md").exists()
    assert "95 % interval" in (tmp_path / "b" / "report.md").read_text()


def test_a_tlog_of_an_aborted_or_cut_run_is_refused(tmp_path, capsys, run):
    _, res = run
    rec = _rounded(res.record)
    for name, kw, word in (("abort.tlog", dict(texts=("CAL: abort: lost link, 12/34, 84 s left",)), "aborted"),
                           ("cut.tlog", dict(end=False), "last frame")):
        _write_tlog(tmp_path / name, rec, **kw)
        out = tmp_path / f"out-{name}"
        assert main(["calibrate", "--from-log", str(tmp_path / name), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0], err
        assert not out.exists()


# ---- bad input: one line naming the field or the cause and the fix, exit 2, nothing written ------------
def _refused(capsys, tmp_path, argv, *words):
    out = tmp_path / "out"
    assert main(["calibrate", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not out.exists()
    assert not list(tmp_path.glob(".out.*"))      # no temporary directory left either
    return err[0]


def _csv(path, t, depth, pwm):
    np.savetxt(path, np.column_stack([t, depth, pwm]), delimiter=",", header="time_s,depth_m,pwm_us", comments="")


def test_a_log_too_short_for_the_fit(tmp_path, capsys, run):
    _, res = run
    r = res.record
    keep = r.t < 25.0
    _csv(tmp_path / "short.csv", r.t[keep], r.depth[keep], r.pwm[keep])
    _refused(capsys, tmp_path, ["--from-log", str(tmp_path / "short.csv")], "25.0 s long", "at least 30 s",
             "record the whole procedure")


def test_a_log_with_no_excitation_of_one_side(tmp_path, capsys, run):
    _, res = run
    r = res.record
    keep = r.u >= -3.0                             # the reverse stairs cut out: the thruster never reversed
    t = np.arange(keep.sum()) * PROFILE.dt
    _csv(tmp_path / "fwd.csv", t, r.depth[keep], r.pwm[keep])
    _refused(capsys, tmp_path, ["--from-log", str(tmp_path / "fwd.csv")], "deadzone_us[0]", "reverse",
             "never commanded below")


def test_a_plant_file_without_a_mass(tmp_path, capsys, run):
    _, res = run
    res.record.write_csv(tmp_path / "rec.csv")
    text = (PLANT_DIR / "paper_vehicle.toml").read_text()
    nomass = tmp_path / "nomass.toml"
    nomass.write_text("\n".join(line for line in text.splitlines() if not line.startswith("mass_kg")))
    line = _refused(capsys, tmp_path, ["--from-log", str(tmp_path / "rec.csv"), "--plant", str(nomass)],
                    "[vehicle] mass_kg", "weighed", "add mass_kg")
    assert "nomass.toml" in line
    _refused(capsys, tmp_path, ["--plant", str(nomass)], "[vehicle] mass_kg")      # the simulated run too
    noadded = tmp_path / "noadded.toml"
    noadded.write_text("\n".join(line for line in text.splitlines() if not line.startswith("added_mass_kg")))
    _refused(capsys, tmp_path, ["--from-log", str(tmp_path / "rec.csv"), "--plant", str(noadded)],
             "[vehicle] added_mass_kg")


def test_a_fit_whose_interval_is_wider_than_the_parameter(tmp_path, capsys):
    """5 cm of sensor noise on an otherwise good run: the fit runs, but an edge's interval is wider than the
    edge itself, so nothing is written."""
    rec = run_procedure(PROFILE, load_plant("paper_vehicle"))
    z = rec.depth + np.random.default_rng(5).normal(0.0, 0.05, len(rec.depth))
    _csv(tmp_path / "noisy.csv", rec.t, z, rec.pwm)
    line = _refused(capsys, tmp_path, ["--from-log", str(tmp_path / "noisy.csv")], "95 % interval",
                    "wider than the value itself", "calibrate again")
    assert any(f in line for f in fitmod.FIELDS.values()), line


def test_outputs_are_all_or_nothing(tmp_path, monkeypatch, run):
    """A failure while writing (here: the figures) leaves no output directory and no temporary one."""
    from host.calibrate import report

    _, res = run

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(report, "_plots", boom)
    with pytest.raises(OSError, match="disk full"):
        report.write_outputs(tmp_path / "cal", res, "test")
    assert not (tmp_path / "cal").exists() and list(tmp_path.iterdir()) == []
    # into an existing directory: its files are replaced only when every new one is made
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "plant.toml").write_text("old")
    with pytest.raises(OSError):
        report.write_outputs(tmp_path / "cal", res, "test")
    assert (tmp_path / "cal" / "plant.toml").read_text() == "old"
    monkeypatch.undo()
    paths = report.write_outputs(tmp_path / "cal", res, "test")
    assert paths["plant"].read_text() != "old" and paths["fit_png"].exists()


def test_read_log_reads_what_calibrate_log_fits(tmp_path, run):
    plant, res = run
    res.record.write_csv(tmp_path / "rec.csv")
    rec = read_log(tmp_path / "rec.csv")
    assert len(rec.t) == len(res.record.t) and np.allclose(rec.depth, res.record.depth, atol=1e-5)
    r2 = calibrate_log(tmp_path / "rec.csv", PROFILE, plant)
    assert r2.fit.u_r == pytest.approx(res.fit.u_r, abs=0.05)


def test_read_log_drops_a_last_row_cut_by_a_killed_logger(tmp_path):
    """The logger's guarantee is whole lines but the last (writers.whole_lines): a row cut inside its PWM
    ("15" of "1515") is dropped, not read as a 15 µs command."""
    rows = [(0.05 * i, 1.0 + 0.001 * i, 1500.0 + (i % 30)) for i in range(40)]
    text = "time_s,depth_m,pwm_us\n" + "".join(f"{t:.2f},{z:.4f},{u:.1f}\n" for t, z, u in rows)
    path = tmp_path / "cut.csv"
    path.write_text(text + "2.00,1.0400,15")
    rec = read_log(path)
    assert len(rec.t) == len(rows)
    assert np.array_equal(rec.pwm, np.array([u for _, _, u in rows]))
    path.write_text(text)                 # a whole file: every row
    assert len(read_log(path).t) == len(rows)


def test_the_fit_uncertainty_as_a_distribution_file(tmp_path, run):
    """plant_dist.toml: plants drawn around the fit with its standard deviations (what a sweep or a tuning
    over the fit's uncertainty draws from)."""
    from host.calibrate.report import write_outputs
    from host.sweep.dist import load_distribution

    _, res = run
    paths = write_outputs(tmp_path / "cal", res, "test")
    dist = load_distribution(str(paths["dist"]))
    draws = [dist.plant(1, i) for i in range(300)]
    f = res.fit
    for name, get in (("u_l", lambda p: p.u_l), ("u_r", lambda p: p.u_r), ("g_r", lambda p: p.g_r),
                      ("B", lambda p: p.buoyancy)):
        x = np.array([get(p) for p in draws])
        sd = f.std[name]
        assert abs(x.mean() - f.value(name)) <= 4 * sd / math.sqrt(len(x)), name
        assert x.std() == pytest.approx(sd, rel=0.2), name
    fixed = load_plant(str(paths["plant"]))
    assert all(p.mass == fixed.mass and p.noise == fixed.noise and p.u_cr == fixed.u_cr for p in draws)


@pytest.mark.parametrize("n", [1, 63, 64, 65, 1000])
@pytest.mark.parametrize("tau", [0.02, 0.1, 0.6])
def test_the_blocked_lag_is_the_first_order_recursion(n, tau):
    u = np.random.default_rng(n).normal(0.0, 30.0, n)
    v, x, a = [], 2.5, math.exp(-0.05 / tau)
    for uk in u:
        v.append(x)
        x = a * x + (1.0 - a) * uk
    assert np.max(np.abs(fitmod.lag(u, 0.05, tau, 2.5) - np.array(v))) < 1e-9


def test_a_plant_file_missing_a_key_points_at_a_plant_file():
    import copy

    from host.plant import plant_from_dict

    d = copy.deepcopy(load_plant("paper_vehicle").raw)
    del d["vehicle"]["mass_kg"]
    with pytest.raises(ValueError, match=r"missing key \[vehicle\] mass_kg; add it \(see host/plants/paper_vehicle.toml\)"):
        plant_from_dict(d, "x.toml")
