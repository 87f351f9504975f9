"""Reproducible tuning of the open choices of ABC, PID and the ArduSub cascade.

Procedure (docs/model.md, "Tuning"): for each controller, an exhaustive grid over its
free parameters; each candidate runs E1 and E2 (120 s warm-up, as the experiments) on
three training plants: the default plant, a 30 % heavier vehicle with 25 % more
buoyancy, and one with 20 % weaker thruster slopes and a 0.3 N disturbance.
The score is the mean over plants of (E1 RMSE + mean E2 window RMSE).  The held-out
plants in host/plants/ (heavy, weak, rough) are not used here.  Lowest score wins; the
full ranking is printed so that the choice can be checked.

Run: python bench/tune.py [abc|pid|ardusub]   (a few minutes per controller on 2 cores)
"""
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor

from codegen.profile import load_profile
from host.experiments import E2_SCHEDULE, E2_WINDOWS, WARMUP_S
from host.metrics import window_metrics
from host.plant import load_plant
from host.sim import simulate


def training_plants():
    base = load_plant()
    v = base.raw["vehicle"]
    heavy = base.with_changes(vehicle={"mass_kg": v["mass_kg"] * 1.3, "added_mass_kg": v["added_mass_kg"] * 1.3,
                                       "net_buoyancy_n": v["net_buoyancy_n"] * 1.25})
    weak = base.with_changes(thruster={"gain_n_per_us": [0.04, 0.048]}, environment={"disturbance_n": 0.3, "seed": 7})
    return [base, heavy, weak]


GRIDS = {
    "abc": {
        "units.length_unit_m": [1e-4, 5e-5, 3e-5, 1e-5],
        "estimator.bandwidth_hz": [0.3, 0.5, 0.8],
        "bounds.omega": [(20.0, 5.5), (17.5, 8.0)],
        "fuzzy.sets": [(0.1, 0.033), (0.3, 0.1)],
    },
    "pid": {
        "pid.kp_us_per_m": [300.0, 600.0, 900.0, 1200.0],
        "pid.ki_us_per_m_s": [50.0, 100.0, 200.0],
        "pid.kd_us_s_per_m": [240.0, 400.0, 600.0, 900.0],
    },
    "ardusub": {
        "ardusub.pos_p": [3.0, 5.0, 8.0],
        "ardusub.vel_p": [12.0, 18.0, 27.0],
        "ardusub.acc_i": [0.02, 0.05, 0.1],
        "ardusub.acc_imax": [1000.0],
    },
}


def apply(profile, combo: dict):
    sections: dict = {}
    for key, val in combo.items():
        sec, name = key.split(".")
        if key == "bounds.omega":
            sections.setdefault("bounds", {}).update({"omega1": val[0], "omega2": val[1]})
        elif key == "fuzzy.sets":  # (outer centre, sigma) for both inputs
            c, w = val
            sections.setdefault("fuzzy", {}).update({"centres": [[-c, 0.0, c]] * 2, "widths": [w, w]})
        else:
            sections.setdefault(sec, {})[name] = val
    return profile.with_changes(**sections)


def score(args):
    kind, combo = args
    p = apply(load_profile(), combo)
    total = 0.0
    for pl in training_plants():
        r1 = simulate(p, pl, kind, 0.5, [(0.0, 0.65)], 85.0, warmup=WARMUP_S)
        e1 = window_metrics(r1, 0.0, 85.0, 0.5)["rmse_m"]
        r2 = simulate(p, pl, kind, 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)
        e2 = sum(window_metrics(r2, a, b, f)["rmse_m"] for a, b, f in E2_WINDOWS) / len(E2_WINDOWS)
        total += e1 + e2
    return total / 3, combo


def main(kind: str) -> None:
    grid = GRIDS[kind]
    keys = list(grid)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*grid.values())]
    with ProcessPoolExecutor(max_workers=2) as ex:
        results = sorted(ex.map(score, [(kind, c) for c in combos]), key=lambda r: r[0])
    print(f"# {kind}: {len(combos)} candidates, score = mean over 3 training plants of E1 RMSE + mean E2 RMSE (m)")
    for s, c in results[:10]:
        print(f"{s:.5f}  {c}")
    print(f"best: {results[0][1]}")


if __name__ == "__main__":
    for k in sys.argv[1:] or ["abc", "pid", "ardusub"]:
        main(k)
