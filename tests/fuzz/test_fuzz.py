"""The uplink fuzzer (fuzz/fuzz_uplink.c, fuzz/run.py): a short libFuzzer run per build (skipped only
without clang), and the standalone replay of the regression inputs and the seed corpus with
AddressSanitizer and UndefinedBehaviorSanitizer, which also shows that the harness's oracle sees the arm acks."""
import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
REGRESSIONS = ROOT / "fuzz" / "regressions"


def fuzz_run():
    spec = importlib.util.spec_from_file_location("fuzz_run", ROOT / "fuzz" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def replay(fr, variant, files):
    exe = fr.build_standalone(variant)
    r = subprocess.run([str(exe), *map(str, files)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return {Path(m.group(1)).name: (int(m.group(2)), int(m.group(3)))
            for m in re.finditer(r"^(\S+): \d+ bytes, invariants held, armed (\d), frames received (\d+)",
                                 r.stdout, re.M)}


@pytest.mark.parametrize("variant", ["unsigned", "signed"])
def test_regression_inputs_and_seeds_replayed_with_the_sanitizers(variant):
    fr = fuzz_run()
    seeds = fr.write_seeds(variant)
    kept = sorted((REGRESSIONS / variant).iterdir())
    assert kept, "fuzz/regressions/" + variant
    got = replay(fr, variant, kept + sorted(seeds.iterdir()))
    assert len(got) == len(kept) + len(list(seeds.iterdir()))
    # the oracle follows the firmware's acks: a seed that arms ends armed, one in MAVLink 1 is refused
    assert got["arm"] == (1, 2) and got["arm_int"][0] == 1 and got["mavlink1"] == (0, 0)
    assert got["param_set_sysid"][0] == 1              # the new SYSID_MYGCS heard, then its arm taken
    # a disarm's late retry after a COMMAND_INT arm is acted on (it was answered ACCEPTED, the vehicle armed)
    assert got["disarm_retry_after_command_int_arm"] == (0, 3)


@pytest.mark.parametrize("variant", ["unsigned", "signed"])
def test_a_short_libfuzzer_run_finds_nothing(variant):
    if shutil.which("clang") is None:
        pytest.skip("clang not found: the libFuzzer build needs clang (apt-get install clang)")
    res = fuzz_run().run(variant, seconds=30)
    assert res["returncode"] == 0 and res["crashes"] == [], res["tail"]
    assert res["execs"] and res["execs"] > 1000, res["tail"]
