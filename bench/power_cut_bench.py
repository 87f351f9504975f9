"""Power cuts over the parameter log on the host port (issue 25, item 5): host/powercut.py's seeded schedule.

    PYTHONPATH=. python bench/power_cut_bench.py [--cuts 1000] [--seed 1] [--variant unsigned|signed|both]

Prints (asserts nothing) per build: the seed, the cuts by kind (inside a record's word, inside a sector erase,
inside a signing-floor record, between operations, during the boot), how many boots loaded the committed record
and how many the torn one that had completed, records written and erases, the violations (0 expected: a
committed value lost, a mix of two records, a floor going back, a PWM off neutral during a boot, no depth control
within the arming time + 1 s) and the wall time. The short version is tests/firmware/test_power_cut.py.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host import powercut  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cuts", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--variant", choices=("unsigned", "signed", "both"), default="both")
    a = ap.parse_args(argv)
    variants = ("unsigned", "signed") if a.variant == "both" else (a.variant,)
    with tempfile.TemporaryDirectory() as d:
        for var in variants:
            t0 = time.perf_counter()
            rep = powercut.run(cuts=a.cuts, seed=a.seed, signed=var == "signed", workdir=d,
                               progress=lambda n, r: print(f"  {n} cuts, {len(r.violations)} violations",
                                                           file=sys.stderr))
            out = rep.as_dict()
            out["variant"], out["wall_s"] = var, round(time.perf_counter() - t0, 1)
            print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
