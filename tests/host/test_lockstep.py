"""SIL lockstep: the Python fixed twin and the generated C (UBSan build) agree on every signal."""
import json
import subprocess
import sys

import numpy as np
import pytest

from codegen.law.design import FloatController, fixed_design
from codegen.profile import load_profile
from host import verify as V
from host.cbuild import CController, sanitizer_env

from codegen.profile_cases import variant_profiles as profiles


@pytest.mark.parametrize("name", ["paper", "rules25", "woc", "step"])
def test_short_verify_zero_lsb_zero_saturation(name):
    res = V.verify(profiles()[name], steps=3000, runs=4, seed=7, sanitize="undefined")
    assert res.mismatch is None, res.mismatch
    assert res.steps == 3000 and res.max_lsb_diff == 0 and res.saturation_events == 0
    assert res.input_clamps > 0  # the adversarial run went beyond the sensor range


def test_verify_reports_first_mismatch(monkeypatch):
    """A twin whose u is one LSB off where u_c0 > 0 is caught: the mismatch names u, its step and the inputs."""
    from codegen.law.emit import FixedTwin

    orig = FixedTwin.step

    def off_by_one(self, st, z_um, zd_um):
        s = orig(self, st, z_um, zd_um)
        return type(s)(**{**s.as_dict(), "u": s.u + (1 if s.u_c0 > 0 else 0)})

    monkeypatch.setattr(FixedTwin, "step", off_by_one)
    res = V.verify(load_profile(), steps=2000, runs=2, seed=3)
    assert res.mismatch is not None and res.mismatch.signal == "u"
    assert abs(res.mismatch.values["python_fixed"] - res.mismatch.values["c_host"]) == 1
    assert len(res.mismatch.inputs) >= 1


def test_cli_verify_json_and_asan_build():
    env = sanitizer_env()
    r = subprocess.run([sys.executable, "-m", "host.cli", "verify", "--steps", "1500", "--runs", "3", "--json",
                        "--sanitize", "address"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["target"] == "host" and out["steps"] == 1500 and out["runs"] == 3
    assert out["max_lsb_diff"] == 0 and out["saturation_events"] == 0
    assert {"theta0", "w_rec", "u", "pwm", "s_eps", "fz"} <= set(out["signals"])


def test_stale_build_never_loaded():
    p = load_profile()
    a = CController(p)
    b = CController(p.with_changes(gains={"kappa": 0.2}))
    assert a.key != b.key
    assert CController(p).key == a.key


def test_batch_equals_single_steps():
    p = load_profile()
    c = CController(p)
    rng = np.random.default_rng(2)
    z = list(int(x) for x in 500_000 + np.cumsum(rng.integers(-3000, 3000, 500)))
    zd = [650_000] * 500
    s1, s2 = c.init(), c.init()
    pw = c.batch(s1, z, zd)
    single = []
    for a, b in zip(z, zd):
        c.step(s2, a, b)
        single.append(s2.pwm)
    assert pw == single and c.to_fstate(s1) == c.to_fstate(s2)


def test_fixed_twin_close_to_float_reference():
    from codegen.variants import variant_for

    p = load_profile()
    fl, fi = FloatController(p), variant_for(p).twin(p)
    fu = 2.0 ** -fixed_design(p).fmt("u")
    sf, si = fl.init(), fi.init()
    rng = np.random.default_rng(4)
    z = 0.5 + np.cumsum(rng.normal(0, 0.002, 3000))
    worst = 0.0
    for k, zm in enumerate(z):
        zd = 0.65 if k > 100 else 0.5
        sf, of = fl.step(sf, float(zm), zd)
        si = fi.step(si, int(round(zm * 1e6)), int(round(zd * 1e6)))
        worst = max(worst, abs(si.u * fu - of.u))
    assert worst < 1.0  # µs: well below the PWM's 1 µs step
