"""Write the E1-E3 trajectories of the float64 references as goldens (float_ref.npz).

Run once before a law's hand-written float reference is replaced by its law module
(issue "One law, one file"); tests/codegen/test_law_goldens.py checks that the law modules
reproduce them to 1e-9 m at every sample.  Usage: python tests/golden/float_ref/make_goldens.py
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from codegen.profile import load_profile  # noqa: E402
from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E3_ERRORS, WARMUP_S  # noqa: E402
from host.plant import load_plant  # noqa: E402
from host.sim import simulate  # noqa: E402

#: (profile, controller) pairs whose float64 reference is kept
CASES = (("paper", "abc"), ("paper", "abc-woc"), ("paper", "pid"), ("robust", "abc"))
RUNS = [("E1", 0.5, E1_SCHEDULE, 85.0), ("E2", 0.5, E2_SCHEDULE, 267.0)] + \
       [(f"E3_{e0:+.2f}", 0.65 + e0, E1_SCHEDULE, 85.0) for e0 in E3_ERRORS]


def runs():
    plant = load_plant("paper_vehicle")
    for prof, ctl in CASES:
        p = load_profile(prof)
        for name, z0, sched, dur in RUNS:
            r = simulate(p, plant, ctl, z0, sched, dur, warmup=WARMUP_S)
            yield f"{prof}/{ctl}/{name}", r


if __name__ == "__main__":
    out = {}
    for key, r in runs():
        out[key + "/z"] = r.z
        print(key, len(r.z))
    np.savez_compressed(Path(__file__).with_name("float_ref.npz"), **out)
