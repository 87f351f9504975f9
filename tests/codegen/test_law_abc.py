"""The paper's ABC and the extended ABC as a law module (codegen/laws/abc.py), flown with --law while the
hand-written forms are still the profiles' default: the float64 form reproduces the hand-written
reference's E1-E3 goldens, the fixed and float32 twins are bit for bit with their C, the round-off
bound holds, and the language's Wang normalisation refuses what it cannot prove."""
from pathlib import Path

import numpy as np
import pytest

from codegen.law import LawError, trace
from codegen.law.design import fixed_design
from codegen.law.f32 import exp_neg_f32
from codegen.law.roundoff import report
from codegen.profile import load_profile

ROOT = Path(__file__).resolve().parents[2]
LAW = str(ROOT / "codegen" / "laws" / "abc.py")
GOLD = ROOT / "tests" / "golden" / "float_ref" / "float_ref.npz"


def _prof(name: str, **changes):
    return load_profile(name).with_changes(law=LAW, **changes)


@pytest.mark.parametrize("profile, controller", [("paper", "abc"), ("paper", "abc-woc"), ("robust", "abc")])
def test_abc_law_reproduces_the_hand_written_float_reference_to_1e_9_m(profile, controller):
    from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E3_ERRORS, WARMUP_S
    from host.plant import load_plant
    from host.sim import simulate

    gold = np.load(GOLD)
    changes = {"thruster": {"deadzone_compensation": False}} if controller == "abc-woc" else {}
    p, plant = _prof(profile, **changes), load_plant("paper_vehicle")
    runs = [("E1", 0.5, E1_SCHEDULE, 85.0), ("E2", 0.5, E2_SCHEDULE, 267.0)] + \
        [(f"E3_{e0:+.2f}", 0.65 + e0, E1_SCHEDULE, 85.0) for e0 in E3_ERRORS]
    worst = 0.0
    for name, z0, sched, dur in runs:
        r = simulate(p, plant, "law", z0, sched, dur, warmup=WARMUP_S)
        want = gold[f"{profile}/{controller}/{name}/z"]
        assert len(r.z) == len(want)
        worst = max(worst, float(np.max(np.abs(r.z - want))))
    assert worst <= 1e-9, worst


@pytest.mark.parametrize("profile, numeric", [("paper", "fixed"), ("robust", "fixed"), ("paper", "f32")])
def test_abc_law_twin_and_host_c_are_bit_for_bit_with_tunables_changed(profile, numeric):
    from host.verify import verify

    res = verify(_prof(profile, numeric=numeric), 3000, runs=2, seed=11)
    assert res.mismatch is None and res.max_lsb_diff == 0 and res.gain_changes > 0


@pytest.mark.skipif(__import__("shutil").which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
@pytest.mark.parametrize("numeric", ["fixed", "f32"])
def test_abc_law_on_the_emulated_cortex_m4(numeric):
    from host.verify import verify

    res = verify(_prof("paper", numeric=numeric), 600, runs=2, seed=12, target="arm")
    assert res.mismatch is None and res.max_lsb_diff == 0


def test_abc_law_proves_every_operation_and_its_round_off_bound_holds():
    """No saturating operation in the fixed step (every one proved), and on random states and inputs
    inside the analysed ranges |fixed - float64| <= the reported bound for every output and state."""
    for name in ("paper", "robust"):
        F = fixed_design(_prof(name))
        assert not any("sat" in line and "abcq_add_sat" in line for line in F.c)
        rows = report(F, n=3000, seed=5)
        assert rows and all(r["holds"] for r in rows), [r for r in rows if not r["holds"]]


def test_exp_neg_f32_is_close_to_exp():
    q = np.linspace(0.0, 30.0, 20001, dtype=np.float32)
    got = np.array([exp_neg_f32(x) for x in q], dtype=np.float64)
    want = np.exp(-q.astype(np.float64))
    assert np.max(np.abs(got - want) / want) < 4e-7
    assert exp_neg_f32(np.float32(90.0)) == 0.0


NORM = """'''Two weights normalised, for the tests.'''
from codegen.law import clip, normalise, round_int

NAME, TITLE, TELEMETRY = "norm", "Norm", ("NORMSTATE", 9, ("u_us",))


def build(L, p):
    z = L.input("zm", 0, 1000, "µm")
    L.input("zd", 0, 1000, "µm")
    w1 = {W1}
    total, (x1, x2) = normalise([w1, 1.0 + 0.0 * z], {FLOOR})
    u = L.let("u", clip(10.0 * x1 - 5.0, -5.0, 5.0), "µs")
    L.let("pwm", 1500.0 + round_int(u), "µs")
    L.telemetry_value("u_us", u)
"""


def test_normalise_gives_shares_in_0_1_and_refuses_what_it_cannot_prove(tmp_path):
    pid = load_profile("pid")
    good = tmp_path / "norm_good.py"
    good.write_text(NORM.replace("{W1}", "z * 0.001").replace("{FLOOR}", "1.0"))
    F = fixed_design(pid, str(good))
    x1 = next(n for n in F.g.nodes if n.op == "share")
    lo, hi = F.ranges[x1.id]
    assert 0.0 <= lo and hi <= 1.0 and F.bound[x1.id][0] == 0      # a share, clamped to [0, 1] in the integer
    neg = tmp_path / "norm_neg.py"
    neg.write_text(NORM.replace("{W1}", "z * 0.001 - 0.5").replace("{FLOOR}", "1.0"))
    with pytest.raises(LawError) as e:
        fixed_design(pid, str(neg))
    assert "norm_neg.py:" in str(e.value) and "weight" in str(e.value) and "\n" not in str(e.value)
    zero = tmp_path / "norm_zero.py"
    zero.write_text(NORM.replace("{W1}", "z * 0.001").replace("{FLOOR}", "0.0"))
    with pytest.raises(LawError) as e:
        trace(str(zero), pid)
    assert "norm_zero.py:" in str(e.value) and "floor" in str(e.value)
