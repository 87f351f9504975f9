"""For sampled plants, a sweep's numbers are `simulate` on that plant with the same seed (real E1, E2)."""
import math

import pytest

from codegen.profile import load_profile
from host.controllers import make_controller
from host.experiments import E2_WINDOWS, WARMUP_S
from host.metrics import last_max_abs_error, window_metrics
from host.sim import simulate
from host.sweep.engine import EXPERIMENTS
from host.sweep.runner import SweepSpec, run_chunk

KINDS = ("abc", "abc-woc", "pid", "ardusub", "c")
EXACT = {"c"}
PLANTS = (0, 1)


@pytest.fixture(scope="module")
def chunk(default_dist):
    spec = SweepSpec(default_dist, 11, 2, [(k, k, "paper") for k in KINDS], [EXPERIMENTS["e1"], EXPERIMENTS["e2"]],
                     chunk=2)
    return spec, run_chunk(spec, 0)


def _rows(result, plant, ctl, exp):
    return {r["window"]: r for r in result["rows"] if (r["plant"], r["controller"], r["experiment"]) == (plant, ctl, exp)}


@pytest.mark.parametrize("kind", KINDS)
def test_sweep_equals_sim(chunk, kind):
    spec, res = chunk
    prof = load_profile("paper")
    for i in PLANTS:
        plant = spec.dist.plant(spec.seed, i)
        ctl = make_controller(kind, prof)
        r1 = simulate(prof, plant, ctl, 0.5, EXPERIMENTS["e1"].schedule, 85.0, warmup=WARMUP_S)
        r2 = simulate(prof, plant, make_controller(kind, prof), 0.5, EXPERIMENTS["e2"].schedule, 267.0, warmup=WARMUP_S)
        got1, got2 = _rows(res, i, kind, "e1")["all"], _rows(res, i, kind, "e2")
        m1 = window_metrics(r1, 0.0, 85.0, 0.5)
        want = [(got1["rmse_m"], m1["rmse_m"]), (got1["ia_m"], m1["ia_m"]),
                (got1["tail_max_abs_error_m"], last_max_abs_error(r1)), (got1["du_rms_us"], m1["du_rms_us"])]
        for k, (a, b, f) in enumerate(E2_WINDOWS):
            m = window_metrics(r2, a, b, f)
            want += [(got2[f"T{k + 1}"]["rmse_m"], m["rmse_m"]), (got2[f"T{k + 1}"]["ia_m"], m["ia_m"]),
                     (got2[f"T{k + 1}"]["du_rms_us"], m["du_rms_us"])]
        if kind in EXACT:
            assert [g for g, _ in want] == [w for _, w in want]
            assert got1["pwm_min_us"] == m1["pwm_min_us"] and got1["pwm_max_us"] == m1["pwm_max_us"]
        else:
            for g, w in want[:2] + want[4:]:
                assert abs(g - w) <= 1e-9 * max(1.0, abs(w))
            assert abs(got1["rmse_m"] - m1["rmse_m"]) <= 1e-9
        assert math.isfinite(got2["T1-T3"]["rmse_m"])


E4_KINDS = ("pid", "c", "abc")


@pytest.fixture(scope="module")
def chunk_e4(default_dist):
    spec = SweepSpec(default_dist, 11, 1, [(k, k, "paper") for k in E4_KINDS] + [("abc@robust", "abc", "robust"),
                                                                                  ("c@robust", "c", "robust")],
                     [EXPERIMENTS["e4"]], chunk=1)
    return spec, run_chunk(spec, 0)


@pytest.mark.parametrize("key", E4_KINDS + ("abc@robust", "c@robust"))
def test_sweep_equals_sim_e4(chunk_e4, key):
    """E4 (the plant changes under way): the batched C plant's scenario is ScenarioPlant's."""
    from host.experiments import E4_CHANGE_S, E4_DURATION_S, E4_SCENARIO

    spec, res = chunk_e4
    kind, _, ref = key.partition("@")
    prof = load_profile(ref or "paper")
    plant = spec.dist.plant(spec.seed, 0)
    r = simulate(prof, plant, make_controller(kind, prof), 0.5, EXPERIMENTS["e4"].schedule, E4_DURATION_S,
                 warmup=WARMUP_S, scenario=E4_SCENARIO)
    got = _rows(res, 0, key, "e4")
    for win, (a, b) in (("all", (0.0, E4_DURATION_S)), ("after_change", (E4_CHANGE_S, E4_DURATION_S))):
        m = window_metrics(r, a, b)
        for k in ("rmse_m", "ia_m", "du_rms_us"):
            if kind in ("pid", "c"):
                assert got[win][k] == m[k], (win, k)
            else:
                assert abs(got[win][k] - m[k]) <= 1e-9 * max(1.0, abs(m[k])), (win, k)


P_KINDS = ("pid", "abc@robust")


@pytest.fixture(scope="module")
def chunk_preview(default_dist):
    import dataclasses

    spec = SweepSpec(default_dist, 11, 1, [("pid", "pid", "paper"), ("abc@robust", "abc", "robust")],
                     [dataclasses.replace(EXPERIMENTS[e], preview=True) for e in ("e2", "e5")], chunk=1, preview=True)
    return spec, run_chunk(spec, 0)


@pytest.mark.parametrize("key", P_KINDS)
def test_sweep_equals_sim_preview(chunk_preview, key):
    """sweep --preview: a lane is simulate with the same plan (built on the distribution's base plant)."""
    from host import preview as pv
    from host.experiments import E5_DURATION_S

    spec, res = chunk_preview
    kind, _, ref = key.partition("@")
    prof = load_profile(ref or "paper")
    plant = spec.dist.plant(spec.seed, 0)
    env = pv.envelope(prof, spec.dist.base)
    for ex, dur, known in ((EXPERIMENTS["e2"], 267.0, True), (EXPERIMENTS["e5"], E5_DURATION_S, True)):
        pre = pv.make_preview(pv.from_pairs(ex.schedule), prof, spec.dist.base, 0.5, dur, known=known, env=env)
        r = simulate(pv.preview_profile(prof, env), plant, kind, 0.5, ex.schedule, dur, warmup=WARMUP_S, preview=pre)
        got = _rows(res, 0, key, ex.name)
        if ex.name == "e2":
            for k, (a, b, f) in enumerate(E2_WINDOWS):
                assert abs(got[f"T{k + 1}"]["rmse_m"] - window_metrics(r, a, b, f)["rmse_m"]) <= 1e-9
        else:
            assert abs(got["all"]["rmse_m"] - window_metrics(r, 0.0, dur, 0.5)["rmse_m"]) <= 1e-9
