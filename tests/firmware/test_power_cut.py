"""Issue 25, item 5: power cuts over the parameter log, through the firmware's host build (host/powercut.py):
torn words, torn erases, torn signing-floor records, cuts between operations and during the boot, each followed
by a power-on from what the cut left. The long run (1,000 cuts per build) is bench/power_cut_bench.py."""
import pytest

from host import powercut


@pytest.mark.parametrize("signed,seed,cuts", [(False, 25, 60), (True, 26, 40)], ids=["unsigned", "signed"])
def test_power_cuts_lose_no_committed_value_tear_no_record_and_always_boot_to_neutral(tmp_path, signed, seed, cuts):
    rep = powercut.run(cuts=cuts, seed=seed, signed=signed, workdir=tmp_path)
    assert rep.violations == []
    assert rep.total == cuts == rep.loaded_committed + rep.loaded_in_flight
    kinds = [k for k in powercut.KINDS if signed or k != "floor"]
    assert all(rep.cuts[k] > 0 for k in kinds), rep.cuts                  # every kind of instant was hit
    assert rep.erases > 0 and rep.records > rep.total // 2
