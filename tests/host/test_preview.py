"""The preview reference generator (host/preview.py, docs/preview.md): schedules, refusals, the plan
and its envelope, the feed through the law's shaping filter, and E2 with the schedule known."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.profile import load_profile
from codegen.reference import Reference, reference_update
from host import preview as pv
from host.cli import main
from host.experiments import E2_SCHEDULE, E2_WINDOWS, WARMUP_S
from host.metrics import window_metrics
from host.plant import load_plant
from host.sim import simulate


@pytest.fixture(scope="module")
def setup():
    prof, plant = load_profile("paper"), load_plant("paper_vehicle")
    return prof, plant, pv.envelope(prof, plant)


def test_feed_makes_the_shaping_filter_produce_the_plan(setup):
    prof, plant, env = setup
    p = pv.plan(pv.from_pairs(E2_SCHEDULE), prof, env, 0.5, 267.0)
    cmd = pv.feed(prof, p.r, 0.5)
    ref, rs = Reference(0.5, 0.0, 0.0), []
    for zd in cmd:
        ref = reference_update(ref, zd, prof.reference_wn, prof.dt, "filter")
        rs.append(ref.r)
    assert np.max(np.abs(np.array(rs) - p.r)) < 1e-9
    assert np.max(np.abs(cmd - p.z_d)) > 0.05       # the input is not the raw set-point: the filter is inverted


def test_plan_starts_early_and_stays_inside_the_envelope(setup):
    prof, plant, env = setup
    ch = pv.from_pairs(E2_SCHEDULE)
    p = pv.plan(ch, prof, env, 0.5, 267.0)
    for (start, tc, end), c in zip(p.starts, ch[1:]):
        assert start < tc < end and tc == c.t
    dt = prof.dt
    v = np.diff(p.r) / dt
    acc = np.diff(v) / dt
    assert v.max() <= env.cruise(1) * 1.001 and -v.min() <= env.cruise(-1) * 1.001
    # down: at most margin x (forward thrust - buoyancy) / mass; up: the reverse
    assert acc.max() <= max(env.force(1), env.force(-1)) / env.mass * 1.01
    late = pv.plan(ch, prof, env, 0.5, 267.0, lead="none")
    assert [s[0] for s in late.starts] == [c.t for c in ch[1:]]


def test_raw_schedule_with_ramps():
    ch = pv.from_pairs([(0, 0.5), (10, 1.5, 40.0), (60, 1.0)])
    z = pv.raw_at(ch, 0.5, np.array([5.0, 10.0, 30.0, 50.0, 55.0, 61.0]))
    assert np.allclose(z, [0.5, 0.5, 1.0, 1.5, 1.5, 1.0])


def test_preview_off_path_is_todays_run(setup):
    prof, plant, env = setup
    sched = [(0.0, 0.5), (10.0, 0.65)]
    a = simulate(prof, plant, "pid", 0.5, sched, 30.0, warmup=5.0)
    pre = pv.make_preview(pv.from_pairs(sched), prof, plant, 0.5, 30.0, known=False, env=env)
    b = simulate(prof, plant, "pid", 0.5, sched, 30.0, warmup=5.0, preview=pre)
    assert np.array_equal(a.z, b.z) and np.array_equal(a.u, b.u) and np.array_equal(a.z_d, b.z_d)


def test_e2_known_ahead_pid(setup):
    prof, plant, env = setup
    sched = pv.from_pairs(E2_SCHEDULE)
    out = {}
    for known in (False, True):
        pre = pv.make_preview(sched, prof, plant, 0.5, 267.0, known=known, env=env)
        r = simulate(pv.preview_profile(prof, env) if known else prof, plant, "pid", 0.5, E2_SCHEDULE, 267.0,
                     warmup=WARMUP_S, preview=pre)
        out[known] = [window_metrics(r, a, b)["rmse_m"] for a, b, _ in E2_WINDOWS] + [window_metrics(r, 0, 267)["rmse_m"]]
    assert out[True][3] <= 0.015                     # the target, whole run
    assert all(k < 0.5 * u for k, u in zip(out[True], out[False]))


def _toml(path, items):
    path.write_text("".join(f"[[change]]\nt_s = {t}\ndepth_m = {d}\n" + (f"ramp_s = {r[0]}\n" if r else "")
                            for t, d, *r in items))
    return str(path)


@pytest.mark.parametrize("items, words", [
    ([(0, 0.5), (20, 0.6), (15, 0.7)], "times must increase"),
    ([(0, 0.5), (20, 7.0)], "setpoint_range_m"),
    ([(0, 0.5), (20, 0.9), (21, 0.5)], "thrust envelope"),
    ([(0, 0.5), (20, 1.5, 1.0)], "faster than the envelope"),
    ([(i * 30, 0.5 + 0.01 * (i % 2)) for i in range(pv.MAX_ITEMS + 1)], "more than the firmware holds"),
])
def test_bad_schedules_refused_one_line_nothing_written(tmp_path, capsys, items, words):
    f = _toml(tmp_path / "s.toml", items)
    out = tmp_path / "run.csv"
    rc = main(["sim", "--controller", "pid", "--schedule", f, "--preview", "--duration", "30", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and words in err[0]
    assert not out.exists()


def test_bad_schedule_file_keys(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text("[[change]]\nt_s = 0\ndepth = 0.5\n")
    assert main(["sim", "--schedule", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "depth" in err[0] and "t_s, depth_m, ramp_s" in err[0]


def test_profile_preview_section_checked(capsys):
    prof = load_profile("paper")
    with pytest.raises(pv.ScheduleError, match="margin"):
        pv.settings(prof.with_changes(preview={"margin": 2.0}))
    with pytest.raises(pv.ScheduleError, match="unknown key"):
        pv.settings(prof.with_changes(preview={"bogus": 1}))
    own = prof.with_changes(preview={"schedule": [[0, 0.5], [10, 0.65]]})
    assert [(c.t, c.depth) for c in pv.profile_schedule(own)] == [(0.0, 0.5), (10.0, 0.65)]


def test_experiments_and_sweep_refuse_a_bad_schedule_before_any_output(tmp_path, capsys):
    f = _toml(tmp_path / "s.toml", [(0, 0.5), (20, 0.6), (15, 0.7)])
    out = tmp_path / "exp"
    assert main(["experiments", "--preview", "--schedule", f, "--out", str(out)]) == 2
    assert "times must increase" in capsys.readouterr().err and not out.exists()
    assert main(["experiments", "--schedule", f, "--out", str(out)]) == 2
    assert "--preview" in capsys.readouterr().err and not out.exists()
    sw = tmp_path / "sw"
    assert main(["sweep", "--n", "2", "--schedule", f, "--out", str(sw)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "times must increase" in err[0] and not sw.exists()
