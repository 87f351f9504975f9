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


def replay(fr, variant, files, snapshot=False, full=False):
    exe = fr.build_standalone(variant, snapshot=snapshot)
    r = subprocess.run([str(exe), *map(str, files)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    got = re.findall(r"^(\S+): \d+ bytes, invariants held, armed (\d), frames received (\d+), commands applied (\d+), "
                     r"downlink ([0-9a-f]{8})$", r.stdout, re.M)
    if full:
        return [(Path(f).name, *x) for f, *x in got]     # in order: every run, the same input more than once
    return {Path(f).name: (int(a), int(n)) for f, a, n, *_ in got}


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
def test_the_boot_once_state_copy_runs_every_input_as_a_fresh_boot_does(variant):
    """The libFuzzer build boots once and copies the state back per input; the same inputs, in sequence, give the
    same armed state, frames, commands and downlink bytes (a hash) as a fresh boot for each."""
    if shutil.which("clang") is None:
        pytest.skip("clang not found: the snapshot build needs clang's section pragma")
    fr = fuzz_run()
    seeds = fr.write_seeds(variant)
    files = sorted((REGRESSIONS / variant).iterdir()) + sorted(seeds.iterdir())
    files = files + files[::-1]                          # each input after others: nothing carries over
    fresh = replay(fr, variant, files, full=True)
    copied = replay(fr, variant, files, snapshot=True, full=True)
    assert len(fresh) == len(files) and copied == fresh
    assert len({run[4] for run in fresh}) > len(fresh) // 4    # the hash tells the inputs apart


@pytest.mark.parametrize("variant", ["unsigned", "signed"])
def test_a_short_libfuzzer_run_finds_nothing(variant):
    if shutil.which("clang") is None:
        pytest.skip("clang not found: the libFuzzer build needs clang (apt-get install clang)")
    res = fuzz_run().run(variant, seconds=30)
    assert res["returncode"] == 0 and res["crashes"] == [], res["tail"]
    assert res["execs"] and res["execs"] > 1000, res["tail"]
