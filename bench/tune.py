"""Fair tuning: every controller with the same budget, the same score and the same training plants.

Procedure (docs/model.md, "Tuning"): for each controller (the paper's ABC, the extended ABC of
robust.toml, the PID, the ArduSub cascade, the ADRC of adrc.toml) an exhaustive grid of the same size (BUDGET
candidates) over its free parameters.  Every candidate runs E1, E2 and E4 (120 s warm-up) on the
training plants: plants drawn from the sweep distribution (host/plants/sweeps/default.toml) with
the training seed TRAIN_SEED (never 1 or 2, the evaluation seeds), the feasible ones only.  The
bundled plants (host/plants/*.toml) are never used.  Score (lower is better, m):

    mean over feasible training plants and the three experiments of the run's RMSE (capped at 10 cm)
    + 0.10 m x (share of those runs that fail the sweep's pass test)

The estimator bandwidth is in every grid (each law gets its best; ADRC's estimator is its own
observer, so its grid has the observer bandwidth omega_o instead); robust.toml has one estimator,
so its [pid] and [ardusub] are compared on the extended ABC's.  ADRC is scored as its float64
reference (controller `law`), as the others are.  The runs are the sweep's own (host.sweep.runner.run_chunk: batched, exact = sim).  The ranking is
printed with a note wherever the winner sits on its grid's edge; `--write` puts the winners'
numbers into codegen/profiles/robust.toml (the extended ABC, and the [pid] and [ardusub] it is
compared with), and ADRC's into codegen/profiles/adrc.toml ([adrc] and the [tunable] box of
omega_c, [0.5, 2] x the winner).  paper.toml is never written: it stays the published law and its E1-E3 numbers.

The search itself is host/tune/core.py (`abcdepth tune` runs it on a calibration's distribution).

Run: python bench/tune.py [paper-abc|robust|pid|ardusub|adrc ...] [--n N] [--round 1|2] [--write]
(round 2: the grids re-centred on round 1's winners where those sat on an edge)
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from host.tune.core import (BUDGET, EXPERIMENTS, FAIL_PENALTY_M, GRIDS, GRIDS_ROUND2, N_TRAIN,  # noqa: E402,F401
                             SHARED, TRAIN_SEED, apply, combos)
from host.tune import core  # noqa: E402


def training_plants():
    """The three training plants of the earlier procedure that produced paper.toml's numbers (the
    default, 30 % heavier with 25 % more buoyancy, 20 % weaker slopes with a 0.3 N disturbance);
    bench/abc_structure.py still scores on them."""
    from host.plant import load_plant

    base = load_plant()
    v = base.raw["vehicle"]
    heavy = base.with_changes(vehicle={"mass_kg": v["mass_kg"] * 1.3, "added_mass_kg": v["added_mass_kg"] * 1.3,
                                       "net_buoyancy_n": v["net_buoyancy_n"] * 1.25})
    weak = base.with_changes(thruster={"gain_n_per_us": [0.04, 0.048]}, environment={"disturbance_n": 0.3, "seed": 7})
    return [base, heavy, weak]


def apply(profile, combo: dict):
    sections: dict = {}
    for key, val in combo.items():
        sec, name = key.split(".")
        if key == "bounds.omega":
            sections.setdefault("bounds", {}).update({"omega1": val[0], "omega2": val[1]})
        elif key == "adrc.omega_c_rad_s":  # the in-flight box follows the value, as the law's default does
            sections.setdefault("adrc", {})[name] = val
            sections.setdefault("tunable", {})["omega_c"] = [0.5 * val, 2.0 * val]
        elif key == "fuzzy.sets":  # (outer centre, sigma) for both inputs
            c, w = val
            sections.setdefault("fuzzy", {}).update({"centres": [[-c, 0.0, c]] * 2, "widths": [w, w]})
        else:
            sections.setdefault(sec, {})[name] = val
    return profile.with_changes(**sections)


def combos(grid: dict) -> list[dict]:
    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*grid.values())]


def tune(name: str, n: int = N_TRAIN, seed: int = TRAIN_SEED, workers: int = 2, rnd: int = 1):
    """bench/tune.py's procedure (host/tune/core.py): the grid alone (no default candidate), on the sweep's
    default distribution, feasible plants only."""
    from codegen.profile import load_profile
    from host.sweep.dist import load_distribution

    if seed in (1, 2):
        raise SystemExit("the training seed must not be an evaluation seed (1, 2)")
    kind, base, grid = (GRIDS if rnd == 1 else GRIDS_ROUND2)[name]
    cs = combos(grid)
    assert len(cs) == BUDGET, (name, len(cs))
    prof = load_profile(base)
    profs = [apply(prof, c) for c in cs]
    res = core.evaluate(kind, profs, prof, load_distribution("default"), seed, n, EXPERIMENTS, workers)
    keep = core.holdable(res, EXPERIMENTS)
    scored = [core.score(core.records_of(res, core.profile_ref(p)), keep) for p in profs]
    results = sorted(((s["score"], s["rmse"], s["fail"], s["osc"], c) for s, c in zip(scored, cs)), key=lambda r: r[0])
    best = results[0][-1]
    print(f"# {name} (round {rnd}): {len(cs)} candidates on {n} plants of seed {seed} (feasible ones), experiments "
          f"{','.join(EXPERIMENTS)}; score = mean RMSE + {FAIL_PENALTY_M} m x fail share")
    for s, rm, fail, osc, c in results[:8]:
        print(f"{s:.5f}  rmse {rm:.5f}  fail {fail:.3f}  osc {osc:.3f}  {c}")
    for key, vals in grid.items():
        if len(vals) > 1 and best[key] in (vals[0], vals[-1]):
            print(f"note: {key} = {best[key]} sits on its grid's edge {vals}")
    print(f"best: {best}")
    return best, results


def _write_keys(name: str, items) -> None:
    """Set `[sec] key = value` lines of codegen/profiles/<name>.toml (the first such key in the
    section; comments and layout kept)."""
    path = Path(__file__).resolve().parent.parent / "codegen" / "profiles" / f"{name}.toml"
    text = path.read_text()
    for key, val in items:
        sec, k = key.split(".")
        pat = re.compile(rf"(\[{sec}\][^\[]*?\n{re.escape(k)}\s*=\s*)(\[[^\]]*\]|[^\s#]+)", re.S)
        rep = "[" + ", ".join(repr(float(x)) for x in val) + "]" if isinstance(val, (list, tuple)) else repr(float(val))
        text, nsub = pat.subn(lambda m: m.group(1) + rep, text, count=1)
        if nsub != 1:
            raise SystemExit(f"{path.name}: [{sec}] {k} not found")
    path.write_text(text)
    print(f"wrote {path.name}")


def write_robust(winners: dict) -> None:
    """Put the winners' numbers into robust.toml (key = value lines, comments kept)."""
    items = []
    for name in ("robust", "pid", "ardusub"):
        for key, val in winners.get(name, {}).items():
            if name != "robust" and key in SHARED:
                continue  # the profile has one estimator: the extended ABC's (the others' winners are printed)
            items.append((key, val))
    if items:
        _write_keys("robust", items)


def write_adrc(winner: dict) -> None:
    """Put ADRC's winner into adrc.toml, with the in-flight box of omega_c re-centred on it as
    `apply` scored it ([0.5, 2] x the value)."""
    items = list(winner.items())
    if "adrc.omega_c_rad_s" in winner:
        wc = winner["adrc.omega_c_rad_s"]
        items.append(("tunable.omega_c", [0.5 * wc, 2.0 * wc]))
    _write_keys("adrc", items)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=list(GRIDS))
    ap.add_argument("--n", type=int, default=N_TRAIN)
    ap.add_argument("--seed", type=int, default=TRAIN_SEED)
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--round", type=int, default=1, choices=(1, 2))
    a = ap.parse_args(argv)
    winners = {}
    for name in a.names:
        winners[name], _ = tune(name, a.n, a.seed, rnd=a.round)
    if a.write:
        write_robust(winners)
        if "adrc" in winners:
            write_adrc(winners["adrc"])


if __name__ == "__main__":
    sys.exit(main())
