"""Issue 28 items 2 and 3: `abcdepth tune` (the search of bench/tune.py on a distribution's plants, a budget,
the fitted dead-zone, the range analysis's refusals) and its verification against the default profile;
`abcdepth calibrate --tune`."""
import json
import math
import tomllib

import pytest

from codegen.generate import render
from codegen.profile import PROFILE_DIR, ProfileError, load_profile
from host.cli import main
from host.plant import PLANT_DIR, load_plant
from host.sweep.dist import load_distribution
from host.tune import core
from host.tune.cli import parse_grid


def _dist_file(path, plant_file):
    """A small distribution around a plant, as calibrate's plant_dist.toml is: normals on the fitted values."""
    p = load_plant(plant_file)
    path.write_text(f"""name = "around-{p.name}"
[vehicle]
mass_kg = {p.raw['vehicle']['mass_kg']}
added_mass_kg = {p.raw['vehicle']['added_mass_kg']}
net_buoyancy_n = {{normal = [{p.buoyancy}, 0.02]}}
[thruster]
deadzone_us = [{{normal = [{p.u_l}, 0.4]}}, {{normal = [{p.u_r}, 0.2]}}]
gain_n_per_us = [{{normal = [{p.g_l}, 0.002]}}, {{normal = [{p.g_r}, 0.002]}}]
""")
    return path


def _fitted_plant(tmp_path, **thruster):
    """A "fitted" plant file: the bundled paper vehicle with another dead-zone (what calibrate would have found)."""
    text = (PLANT_DIR / "paper_vehicle.toml").read_text()
    data = tomllib.loads(text)
    th = dict(data["thruster"], **thruster)
    from host.sweep.dist import plant_toml

    data["thruster"] = th
    path = tmp_path / "fitted.toml"
    path.write_text(plant_toml(data))
    return path


# ---- the library: budget, grids ---------------------------------------------------------------------
def test_the_budget_samples_the_grid_seeded_and_keeps_the_default_first():
    grid = core.GRIDS_ROUND2["pid"][2]
    full = core.combos(grid)
    a = core.candidates(grid, 10, seed=5)
    assert len(a) == 10 and a[0] == {} and all(c in full for c in a[1:])
    assert len({json.dumps(c, sort_keys=True) for c in a[1:]}) == 9
    assert core.candidates(grid, 10, seed=5) == a                     # deterministic
    assert core.candidates(grid, 10, seed=6) != a                     # and the seed matters
    assert core.candidates(grid, 1000, seed=5) == [{}] + full         # the whole grid when it fits
    with pytest.raises(ProfileError):
        core.candidates(grid, 0, seed=5)


def test_any_law_gets_a_grid_from_its_tunables_inside_their_boxes():
    for name in ("pid", "adrc", "robust"):
        prof = load_profile(name)
        grid = core.law_grid(prof)
        from codegen.law.design import graph

        decls = {d.key: d for d in graph(prof, prof.law).decls("tunable")}
        assert decls and {k for k, d in decls.items() if d.box[0] < d.box[1]} <= set(grid), (name, grid)
        for key, vals in grid.items():
            if key in decls:
                lo, hi = decls[key].box
                assert all(lo <= v <= hi for v in vals) and decls[key].value in vals, (key, vals)
        for combo in core.combos(grid)[:3]:
            core.apply(prof, combo)                                       # every point a valid profile


def test_grid_items_are_parsed_or_refused_in_one_line():
    prof = load_profile("pid")
    assert parse_grid(["pid.kp_us_per_m=750,500,600"], prof) == {"pid.kp_us_per_m": [500.0, 600.0, 750.0]}
    for bad, word in (("pid.kp_us_per_m", "SECTION.KEY=V1"), ("pid.nokey=1,2", "[pid] nokey"),
                      ("pid.kp_us_per_m=a,b", "numbers"), ("thruster.deadzone_compensation=1", "not a number"),
                      ("pid.kp_us_per_m=nan", "finite")):
        with pytest.raises(ProfileError, match=None) as ei:
            parse_grid([bad], prof)
        assert word in str(ei.value), (bad, str(ei.value))


def test_gains_the_range_analysis_cannot_prove_are_refused():
    bad = load_profile("pid").with_changes(pid={"integral_limit_us": 1e12})
    with pytest.raises(ProfileError) as ei:
        core.check_provable(bad, "the winner")
    assert "range analysis" in str(ei.value) and "int32" in str(ei.value)
    core.check_provable(load_profile("pid"), "the default")          # a profile it proves passes


# ---- the command's refusals: one line, exit 2, nothing written ------------------------------------------
def _refused(capsys, tmp_path, argv, *words):
    out = tmp_path / "out"
    assert main(["tune", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not out.exists()
    assert not list(tmp_path.glob(".out.*"))
    return err[0]


def test_tune_refusals(tmp_path, capsys):
    plant = _fitted_plant(tmp_path)
    base = ["--plant", str(plant), "--budget", "2", "--tune-n", "1", "--verify-n", "1", "--workers", "1"]
    _refused(capsys, tmp_path, base + ["--controller", "nolaw"], "--controller", "pid")
    _refused(capsys, tmp_path, base + ["--controller", "ardusub"], "ardusub", "never generated")
    _refused(capsys, tmp_path, base + ["--controller", "pid", "--profile", "paper"], "flies the law 'abc'",
             "--profile pid")
    _refused(capsys, tmp_path, base + ["--controller", "law"], "--law PATH")
    _refused(capsys, tmp_path, base, "--controller NAME")
    _refused(capsys, tmp_path, base + ["--controller", "pid", "--grid", "pid.nokey=1"], "[pid] nokey")
    (tmp_path / "bad_dist.toml").write_text('name = "x"\n[vehicle]\nmass_kg = {uniform = [2.0, 1.0]}\n')
    _refused(capsys, tmp_path, base + ["--controller", "pid", "--dist", str(tmp_path / "bad_dist.toml")],
             "mass_kg", "lo <= hi")
    _refused(capsys, tmp_path, ["--plant", str(tmp_path / "none.toml"), "--controller", "pid"], "none.toml")
    # a base profile the range analysis cannot prove: refused before any run
    text = (PROFILE_DIR / "pid.toml").read_text()
    (tmp_path / "wide.toml").write_text(text.replace("integral_limit_us = 25.5", "integral_limit_us = 1e12"))
    _refused(capsys, tmp_path, base + ["--controller", "pid", "--profile", str(tmp_path / "wide.toml")],
             "range analysis", "int32")
    # a dead-zone that does not fit the profile's band
    wide = _fitted_plant(tmp_path, deadzone_us=[-40.0, 40.0], saturation_us=[-65.5, 60.0])
    _refused(capsys, tmp_path, ["--plant", str(wide), "--controller", "pid"], "dead-zone", "saturation_us")


def test_calibrate_tune_options_need_tune(tmp_path, capsys):
    assert main(["calibrate", "--plant", "paper_vehicle", "--controller", "pid", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tune" in err[0]
    assert not (tmp_path / "o").exists()


# ---- end to end (slow): the command, the written profile, the scored metric recomputed ---------------------
@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    plant = _fitted_plant(tmp, deadzone_us=[-38.5, 7.6])
    dist = _dist_file(tmp / "dist.toml", plant)
    argv = ["tune", "--plant", str(plant), "--dist", str(dist), "--controller", "pid", "--budget", "4", "--tune-n", "3",
            "--verify-n", "3", "--min-gain", "0"]
    assert main([*argv, "--workers", "2", "--out", str(tmp / "a"), "--json"]) == 0
    assert main([*argv, "--workers", "1", "--out", str(tmp / "b")]) == 0
    return tmp, plant, dist


def test_tune_writes_a_profile_with_the_fitted_dead_zone_that_generates(tuned):
    tmp, plant, _ = tuned
    out = tmp / "a"
    for f in ("profile.toml", "default_profile.toml", "report.md", "verify.png", "tune.json"):
        assert (out / f).stat().st_size > 0, f
    p, d = load_profile(out / "profile.toml"), load_profile(out / "default_profile.toml")
    assert (p.u_l, p.u_r) == (-38.5, 7.6) == (d.u_l, d.u_r)
    assert p.law == "pid" and d.raw["pid"] == load_profile("pid").raw["pid"]          # the default keeps the profile's gains
    render(p)                                                          # what abcdepth generate does
    j = json.loads((out / "tune.json").read_text())
    best = j["best"]
    for key, v in best.items():
        sec, k = key.split(".")
        assert p.raw[sec][k] == v
    rep = (out / "report.md").read_text()
    assert f"**Fly `{'profile.toml' if j['verdict'] == 'tuned' else 'default_profile.toml'}`**" in rep


def test_tune_is_deterministic_whatever_the_workers(tuned):
    tmp, _, _ = tuned
    for f in ("profile.toml", "tune.json", "report.md"):
        assert (tmp / "a" / f).read_text() == (tmp / "b" / f).read_text(), f


def test_the_tuned_profile_scores_no_worse_than_the_default_on_the_fitted_distribution(tuned):
    """Recomputed from the written files: both profiles on the training plants of the fit's distribution,
    scored as the tuning scores (mean RMSE capped + penalty x fail share)."""
    tmp, _, dist = tuned
    j = json.loads((tmp / "a" / "tune.json").read_text())
    p, d = load_profile(tmp / "a" / "profile.toml"), load_profile(tmp / "a" / "default_profile.toml")
    res = core.evaluate("pid", [p, d], d, load_distribution(dist), j["train_seed"], j["train_n"])
    keep = core.holdable(res, core.EXPERIMENTS, tuple(j["classes"]))
    sp = core.score(core.records_of(res, core.profile_ref(p)), keep)["score"]
    sd = core.score(core.records_of(res, core.profile_ref(d)), keep)["score"]
    assert sp <= sd
    assert sd == pytest.approx(j["train"]["default"]["score"], abs=1e-12)
    # the winner is the candidates' lowest score (min-gain 0), and candidate 0 is the default
    scored = [c for c in j["candidates"] if c["status"] == "scored"]
    low = min(scored, key=lambda c: (c["score"], c["index"]))
    assert j["best_index"] == low["index"] and sp == pytest.approx(low["score"], abs=1e-12)
    assert j["candidates"][0]["combo"] == {}


def test_the_verification_compares_both_on_the_same_other_plants(tuned):
    tmp, _, _ = tuned
    j = json.loads((tmp / "a" / "tune.json").read_text())
    v = j["verify"]
    assert v["seed"] == j["train_seed"] + 1 and v["n"] == 3
    assert set(v["experiments"]) == {"e1", "e2", "e4"}
    st, sd = v["score"]["tuned"], v["score"]["default"]
    pt = sum(e["tuned"]["n_pass"] for e in v["experiments"].values())
    pd = sum(e["default"]["n_pass"] for e in v["experiments"].values())
    want = "tuned" if (not v["same_profile"] and st["score"] <= sd["score"] and pt >= pd) else "default"
    assert j["verdict"] == want
    assert f"{st['score']:.4f}" in j["why"] and f"{sd['score']:.4f}" in j["why"]


def test_no_training_plant_that_can_hold_depth_is_refused(tmp_path, capsys):
    weak = _fitted_plant(tmp_path, gain_n_per_us=[0.004, 0.004])      # a tenth of the thrust: cannot hold depth
    _refused(capsys, tmp_path, ["--plant", str(weak), "--controller", "pid", "--budget", "1", "--tune-n", "1",
                                "--workers", "1"], "can hold depth", "training plants")


def test_calibrate_tune_end_to_end_on_the_simulated_vehicle(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate", "--plant", "paper_vehicle", "--profile", "pid", "--out", str(out), "--tune",
                 "--budget", "3", "--tune-n", "2", "--verify-n", "2", "--workers", "2", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    fitted = load_plant(out / "plant.toml")
    p = load_profile(out / "tune" / "profile.toml")
    assert (p.u_l, p.u_r) == (round(fitted.u_l, 2), round(fitted.u_r, 2))
    assert j["tune"]["controller"] == "pid" and j["tune"]["distribution"].startswith("the fit's distribution")
    assert math.isfinite(j["tune"]["train"]["default"]["score"])
    render(p)
