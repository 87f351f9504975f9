"""Profile loading and validation: every refusal names its key, valid profiles load."""
import copy
import subprocess
import sys
import tomllib

import pytest

from codegen.profile import PROFILE_DIR, ProfileError, load_profile, profile_from_dict
from codegen.laws.abc_profile import omega_limit, settings as S


@pytest.fixture()
def data():
    with open(PROFILE_DIR / "paper.toml", "rb") as f:
        return tomllib.load(f)


def test_paper_profile_loads_with_published_gains():
    p = load_profile("paper")
    assert (S(p).lam, S(p).gamma, S(p).kappa, S(p).epsilon) == (0.6, 0.01, 0.1, 0.1)
    assert (p.u_l, p.u_r, p.u_cl, p.u_cr) == (-40.0, 7.0, -65.5, 32.5)
    assert S(p).omega1 + S(p).omega2 <= omega_limit(p.raw['thruster']) == 25.5
    assert S(p).n_rules == S(p).sets ** len(S(p).inputs)


def test_hash_is_stable_and_sensitive(data):
    a = profile_from_dict(copy.deepcopy(data)).sha256
    assert a == profile_from_dict(copy.deepcopy(data)).sha256
    data["gains"]["kappa"] = 0.2
    assert profile_from_dict(data).sha256 != a


def _refused(data, *words):
    with pytest.raises(ProfileError) as ei:
        profile_from_dict(data, src="t.toml")
    msg = str(ei.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_missing_key(data):
    del data["gains"]["kappa"]
    _refused(data, "missing", "[gains] kappa")


def test_missing_section(data):
    del data["fuzzy"]
    _refused(data, "missing", "[fuzzy]")


def test_unknown_key(data):
    data["gains"]["kapa"] = 0.1
    _refused(data, "unknown", "kapa")


@pytest.mark.parametrize("key", ["lambda", "gamma", "kappa", "epsilon"])
@pytest.mark.parametrize("value", [0.0, -0.5])
def test_non_positive_gain(data, key, value):
    data["gains"][key] = value
    _refused(data, f"[gains] {key}", "> 0")


def test_deadzone_outside_saturation(data):
    data["thruster"]["deadzone_us"] = [-70.0, 7.0]
    _refused(data, "deadzone_us", "saturation_us")
    data["thruster"]["deadzone_us"] = [-40.0, 32.5]
    _refused(data, "deadzone_us")


def test_omega_sum_above_remark7_bound(data):
    data["bounds"]["omega1"] = 20.0
    data["bounds"]["omega2"] = 6.0
    _refused(data, "omega1 + omega2", "25.5")


def test_omega_sum_at_bound_is_accepted(data):
    data["bounds"]["omega1"] = 20.0
    data["bounds"]["omega2"] = 5.5
    assert S(profile_from_dict(data)).omega1 == 20.0


def test_wrong_type(data):
    data["thruster"]["deadzone_compensation"] = "yes"
    _refused(data, "deadzone_compensation", "true or false")


def test_fuzzy_shape_checked(data):
    data["fuzzy"]["centres"][0] = [-0.1, 0.1]
    _refused(data, "centres[0]")


def test_cli_reports_one_line_and_nonzero(tmp_path, data):
    import tomllib  # noqa: F401

    bad = tmp_path / "bad.toml"
    text = (PROFILE_DIR / "paper.toml").read_text().replace("kappa = 0.1", "kappa = -1.0")
    bad.write_text(text)
    r = subprocess.run([sys.executable, "-m", "host.cli", "sim", "--profile", str(bad), "--duration", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "[gains] kappa" in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""
