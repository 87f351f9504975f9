"""The ADRC profile's tuned numbers (bench/tune.py --round 2 --write; docs/model.md, "Fair tuning"):
a point of the tuning grid, the in-flight box of omega_c around it as the tuner writes it, and the
law's declared box the profile's."""
import importlib.util
from pathlib import Path

from codegen.profile import load_profile
from host.controllers import make_controller

ROOT = Path(__file__).resolve().parents[2]


def _tune():
    spec = importlib.util.spec_from_file_location("tune", ROOT / "bench" / "tune.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_adrc_profile_holds_a_tuned_point_inside_its_tunable_box():
    p = load_profile("adrc")
    a, box = p.raw["adrc"], p.raw["tunable"]["omega_c"]
    wc = a["omega_c_rad_s"]
    assert box[0] < wc < box[1] and box == [0.5 * wc, 2.0 * wc]
    kind, base, grid = _tune().GRIDS_ROUND2["adrc"]
    assert (kind, base) == ("law", "adrc")
    for key, vals in grid.items():
        sec, k = key.split(".")
        assert p.raw[sec][k] in vals, key
    (t,) = make_controller("law", p).tunables
    assert (t.key, t.param, t.lo, t.hi, t.default) == ("omega_c", "ADRC_WC", box[0], box[1], wc)
