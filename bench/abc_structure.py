"""Does the ABC's fuzzy structure explain why the tuned PID wins E2?  An ablation study.

bench/tune.py searches the ABC's numeric open choices with the fuzzy structure fixed by
design (docs/model.md, assumption 2).  This study varies the structure itself, down to a
single rule (Xi = 1: no approximator left, a constant adaptive bias), each with the
length unit L searched, scored exactly as bench/tune.py does (three training plants, E1 +
mean E2 window RMSE).  For each structure's best L it then runs E2 on the default plant
and compares every window with the tuned PID of the profile.

Run: python bench/abc_structure.py   (about two minutes on 2 cores); prints a table.
"""
import itertools
from concurrent.futures import ProcessPoolExecutor

from codegen.profile import load_profile
from host.experiments import E2_SCHEDULE, E2_WINDOWS, WARMUP_S
from host.metrics import window_metrics
from host.plant import load_plant
from host.sim import simulate

from tune import training_plants  # bench/ is the script's directory

LENGTH_UNITS = [3e-5, 5e-5, 1e-4, 2e-4]


def _sets(inputs: list[str], centres: list[float], sigma: float) -> dict:
    return {"inputs": inputs, "sets": len(centres), "centres": [centres] * len(inputs), "widths": [sigma] * len(inputs)}


STRUCTURES = {
    "9 rules: e, e' x 3 sets at 0, ±0.3, sigma 0.1 (profile)": _sets(["e", "de"], [-0.3, 0.0, 0.3], 0.1),
    "3 rules: e x 3 sets at 0, ±0.3, sigma 0.1": _sets(["e"], [-0.3, 0.0, 0.3], 0.1),
    "2 rules: e x 2 sets at ±0.1, sigma 0.033": _sets(["e"], [-0.1, 0.1], 0.1 / 3),
    "2 rules: e x 2 sets at ±0.05, sigma 0.017": _sets(["e"], [-0.05, 0.05], 0.05 / 3),
    "1 rule (no approximator: Xi = 1)": _sets(["e"], [0.0], 0.1),
}


def _e2_windows(profile, plant, kind: str) -> list[float]:
    r = simulate(profile, plant, kind, 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)
    return [window_metrics(r, a, b, f)["rmse_m"] for a, b, f in E2_WINDOWS]


def _score(args) -> tuple[float, str, float]:
    """Training score of one (structure, L) candidate, as bench/tune.py scores it."""
    name, length_unit, kind = args
    p = load_profile()
    if kind == "abc":
        p = p.with_changes(fuzzy=STRUCTURES[name], units={"length_unit_m": length_unit})
    total = 0.0
    for pl in training_plants():
        r1 = simulate(p, pl, kind, 0.5, [(0.0, 0.65)], 85.0, warmup=WARMUP_S)
        total += window_metrics(r1, 0.0, 85.0, 0.5)["rmse_m"] + sum(_e2_windows(p, pl, kind)) / len(E2_WINDOWS)
    return total / 3, name, length_unit


def main() -> None:
    cands = [(n, u, "abc") for n, u in itertools.product(STRUCTURES, LENGTH_UNITS)] + [("PID", 0.0, "pid")]
    with ProcessPoolExecutor(max_workers=2) as ex:
        scores = list(ex.map(_score, cands))
    pid_score = next(s for s, n, _ in scores if n == "PID")
    best = {}
    for s, n, u in scores:
        if n != "PID" and (n not in best or s < best[n][0]):
            best[n] = (s, u)
    prof, plant = load_profile(), load_plant()
    pid = _e2_windows(prof, plant, "pid")
    print("# ABC fuzzy structure vs the tuned PID (score = mean over 3 training plants of E1 RMSE + mean E2 RMSE)")
    print(f"# PID (profile gains): score {pid_score:.4f} m; E2 on the default plant T1/T2/T3 "
          + " / ".join(f"{x * 100:.2f}" for x in pid) + " cm")
    print("| structure | best L m | score m | vs PID score | E2 T1 / T2 / T3 cm (default plant) | windows below PID |")
    print("|---|---|---|---|---|---|")
    for n, (s, u) in sorted(best.items(), key=lambda kv: kv[1][0]):
        w = _e2_windows(prof.with_changes(fuzzy=STRUCTURES[n], units={"length_unit_m": u}), plant, "abc")
        below = sum(a < b for a, b in zip(w, pid))
        print(f"| {n} | {u:g} | {s:.4f} | {100 * (s / pid_score - 1):+.0f} % | "
              + " / ".join(f"{x * 100:.2f}" for x in w) + f" | {below} of 3 |", flush=True)


if __name__ == "__main__":
    main()
