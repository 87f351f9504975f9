"""Issue 28's "What must be true", computed: calibrate, tune on the fit's distribution, fly on the true plant.

Plants: bench/calib_bench.py's (the sweep's default distribution with a periodic disturbance up to
--dist-max N and both slopes varying by up to --gain-var-max), the first --n that are not infeasible.
For each plant:

1. the simulated calibration with --profile (host/calibrate): the dead-zone edges and slopes against
   the truth and whether each 95 % interval holds it (calib_bench.py's table, the issue's first item);
2. `abcdepth tune`'s search (host/tune) for --controller on the fit's distribution (plant_dist.toml's
   data), --budget candidates on --tune-n plants: the tuned profile (it must pass the range analysis);
3. the oracle: the same search on the true plant itself (a distribution with every value fixed at the
   truth, the plants differing in their noise and disturbance phases), starting from the true dead-zone;
4. E1 and E2 (120 s warm-up) on the true plant (its own noise seed) with the default profile (its own
   gains, the fitted dead-zone: what `calibrate` alone writes), the tuned one and the oracle: RMSE.

Printed: the calibration table; how many plants the tuned profile's E1 and E2 RMSE are both no worse
than the default's on (target >= 90 %); the median of tuned / oracle RMSE per experiment (target
<= 1.10); the wall time.  A plant whose run aborts or whose fit or tuning is refused counts as a miss.

    .venv/bin/python bench/tune_bench.py [--n 100] [--seed 5150] [--jobs 2] [--controller pid] [--profile pid]
        [--budget 10] [--tune-n 6]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import calib_bench  # noqa: E402  (bench/ is this script's directory)

from codegen import calibration as cal  # noqa: E402
from codegen.profile import load_profile  # noqa: E402
from host.sweep.runmetrics import feasibility  # noqa: E402


def true_plant_distribution(pl):
    """Every value fixed at the plant's: plants differ only in their [environment] seed."""
    from host.sweep.dist import Distribution

    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in pl.raw.items()}
    d["environment"].pop("seed", None)
    d["name"] = f"{pl.name}-true"
    return Distribution(d, f"{pl.name} itself")


def rmse_on(profile, plant, kind: str) -> dict:
    """E1 and E2 RMSE (m) on `plant` itself: host.sim.simulate with the sweep's metrics (E2: the three
    windows' samples together)."""
    from host.sim import simulate
    from host.sweep.engine import EXPERIMENTS as EX
    from host.sweep.runmetrics import run_rows

    out = {}
    band = (profile.neutral_us + profile.u_cl, profile.neutral_us + profile.u_cr)
    for e in ("e1", "e2"):
        ex = EX[e]
        run = simulate(profile, plant, kind, ex.z0s[0], ex.schedule, ex.duration, warmup=ex.warmup)
        out[e] = run_rows(e, run, ex.z0s[0], ex.duration, band)[-1][1]["rmse_m"]
    return out


def one(job) -> dict:
    from host.calibrate.api import calibrate_plant, fitted_profile
    from host.sweep.dist import Distribution
    from host.tune import core
    from host.tune.cli import resolve_target

    a, i = job
    prof = load_profile(a["profile"])
    pl = calib_bench.distribution(a["dist_max"], a["dist_period"], a["gain_var_max"], a["gain_period"]).plant(a["seed"], i)
    row = {"i": i, "plant": pl.name, "class": feasibility(pl, cal.band(prof))[0], "dist": pl.dist,
           "dist_period": pl.dist_period, "gain_var": pl.gain_var, "gain_period": pl.gain_period}
    t0 = time.time()
    try:
        res = calibrate_plant(prof, pl)
    except Exception as exc:  # noqa: BLE001 - the bench reports every refusal and abort
        row["error"] = "calibration: " + str(exc).splitlines()[0][:100]
        return row
    row["wall"] = time.time() - t0
    calib_bench.fit_row(row, res, pl)
    try:
        name, kind, _, grid = resolve_target(a["controller"], None, None, base_profile=prof)
        default = fitted_profile(prof, res.fit.u_l, res.fit.u_r)
        fit_dist = Distribution(res.dist_dict, "the fit's distribution")
        tuned = core.tune(name, kind, default, grid, fit_dist, n=a["tune_n"], seed=a["tune_seed"],
                          budget=a["budget"]).best.profile
        core.check_provable(tuned, "the tuned profile")
        oracle = core.tune(name, kind, fitted_profile(prof, pl.u_l, pl.u_r), grid, true_plant_distribution(pl),
                           n=a["tune_n"], seed=a["tune_seed"], budget=a["budget"]).best.profile
    except Exception as exc:  # noqa: BLE001
        row["error"] = "tuning: " + str(exc).splitlines()[0][:100]
        return row
    for tag, p in (("default", default), ("tuned", tuned), ("oracle", oracle)):
        row[tag] = rmse_on(p, pl, kind)
    row["tuned_is_default"] = tuned.sha256 == default.sha256
    row["wall_all"] = time.time() - t0
    return row


def _line(r) -> str:
    head = f"{r['plant']:<22s} {r['class']:<9s} d {r['dist']:.2f} N, g {100 * r['gain_var']:4.1f} %"
    if "error" in r:
        return f"{head}  MISS: {r['error']}"
    cm = lambda e: "/".join(f"{100 * r[t][e]:.2f}" for t in ("default", "tuned", "oracle"))  # noqa: E731
    return (f"{head}  u_l {r['u_l']:+.2f} u_r {r['u_r']:+.2f} g_l {r['g_l']:+.1f} % g_r {r['g_r']:+.1f} %  "
            f"E1 {cm('e1')} cm  E2 {cm('e2')} cm (default/tuned/oracle){'  [default kept]' if r['tuned_is_default'] else ''}"
            f"  {r['wall_all']:.0f} s")


def summary(rows, a, skipped, wall) -> str:
    N = len(rows)
    done = [r for r in rows if "error" not in r]
    ca = argparse.Namespace(seed=a.seed, dist_max=a.dist_max, dist_period=a.dist_period, gain_var_max=a.gain_var_max,
                            gain_period=a.gain_period, jobs=a.jobs)
    fit_rows = [{k: v for k, v in r.items() if not (k == "error" and v.startswith("tuning"))} for r in rows]
    out = ["## 1. The fit (calib_bench.py's table on these plants)", "", calib_bench.summary(fit_rows, ca, skipped, wall), ""]
    ok = sum(1 for r in done if r["tuned"]["e1"] <= r["default"]["e1"] and r["tuned"]["e2"] <= r["default"]["e2"])
    ok1 = {e: sum(1 for r in done if r["tuned"][e] <= r["default"][e]) for e in ("e1", "e2")}
    tol = sum(1 for r in done if all(r["tuned"][e] <= 1.01 * r["default"][e] for e in ("e1", "e2")))
    kept = sum(1 for r in done if r["tuned_is_default"])
    out += [f"## 2. Tuned for the fitted plant ({a.controller}, profile {a.profile}; budget {a.budget}, {a.tune_n} "
            f"training plants per tuning, seed {a.tune_seed})", "",
            f"{N} plants; {len(done)} calibrated and tuned; {N - len(done)} misses (aborted, refused); the tuned "
            f"profile is the default (no candidate better) on {kept}", "",
            "| figure | target | measured | met |", "|---|---|---|---|",
            f"| tuned E1 and E2 RMSE both no worse than the default's (true plant) | >= 90 % of plants | {ok}/{N} "
            f"({100 * ok / N:.0f} %) | {'yes' if ok >= 0.9 * N else 'no'} |",
            f"| ... E1 alone / E2 alone | | {ok1['e1']}/{N} / {ok1['e2']}/{N} | |",
            f"| ... both within 1 % of the default's | | {tol}/{N} | |"]
    for e in ("e1", "e2"):
        ratios = sorted(r["tuned"][e] / r["oracle"][e] for r in done)
        dr = sorted(r["default"][e] / r["oracle"][e] for r in done)
        if ratios:
            med = statistics.median(ratios)
            out.append(f"| {e.upper()} RMSE tuned / oracle, median | <= 1.10 | {med:.3f} (p90 "
                       f"{ratios[min(len(ratios) - 1, int(0.9 * len(ratios)))]:.3f}; default / oracle median "
                       f"{statistics.median(dr):.3f}) | {'yes' if med <= 1.10 else 'no'} |")
    if done:
        for e in ("e1", "e2"):
            out.append(f"\n{e.upper()} median RMSE: default {100 * statistics.median(r['default'][e] for r in done):.2f} cm, "
                       f"tuned {100 * statistics.median(r['tuned'][e] for r in done):.2f} cm, oracle "
                       f"{100 * statistics.median(r['oracle'][e] for r in done):.2f} cm")
        out.append(f"\nwall time per plant (calibration + two tunings + six runs): median "
                   f"{statistics.median(r['wall_all'] for r in done):.0f} s; {wall:.0f} s in all with {a.jobs} jobs")
    for r in rows:
        if "error" in r:
            out.append(f"- {r['plant']} ({r['class']}): {r['error']}")
    return "\n".join(out)


def _keep(r: dict, path) -> None:
    import json

    print(_line(r), file=sys.stderr, flush=True)
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(r) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="plants that are not infeasible")
    ap.add_argument("--seed", type=int, default=5150, help="the plants' seed (5150: never used in development)")
    ap.add_argument("--profile", default="pid")
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--budget", type=int, default=10)
    ap.add_argument("--tune-n", type=int, default=6)
    ap.add_argument("--tune-seed", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dist-max", type=float, default=0.5)
    ap.add_argument("--dist-period", type=float, nargs=2, default=(15.0, 60.0))
    ap.add_argument("--gain-var-max", type=float, default=0.15)
    ap.add_argument("--gain-period", type=float, nargs=2, default=(60.0, 180.0))
    ap.add_argument("--rows", default=None, metavar="FILE", help="also write each plant's row to FILE (JSON lines)")
    ap.add_argument("--summary-of", default=None, metavar="FILE",
                    help="print the summary of the rows in FILE (a run of --rows, finished or not) and exit")
    a = ap.parse_args(argv)
    if a.summary_of:
        import json

        rows = [json.loads(x) for x in Path(a.summary_of).read_text().splitlines() if x.strip()]
        a.n = len(rows)
    args = {"seed": a.seed, "profile": a.profile, "controller": a.controller, "budget": a.budget, "tune_n": a.tune_n,
            "tune_seed": a.tune_seed, "dist_max": a.dist_max, "dist_period": tuple(a.dist_period),
            "gain_var_max": a.gain_var_max, "gain_period": tuple(a.gain_period)}
    prof = load_profile(a.profile)
    dist = calib_bench.distribution(a.dist_max, a.dist_period, a.gain_var_max, a.gain_period)
    idx, skipped, i = [], 0, 0
    while len(idx) < a.n:
        if feasibility(dist.plant(a.seed, i), cal.band(prof))[0] == "infeasible":
            skipped += 1
        else:
            idx.append(i)
        i += 1
    if a.summary_of:
        print(summary(rows, a, skipped, float("nan")))
        return 0
    t0 = time.time()
    jobs = [(args, i) for i in idx]
    rows = []
    if a.jobs > 1:
        from multiprocessing import get_context

        with get_context("spawn").Pool(a.jobs) as pool:
            for r in pool.imap(one, jobs):
                rows.append(r)
                _keep(r, a.rows)
    else:
        for j in jobs:
            rows.append(one(j))
            _keep(rows[-1], a.rows)
    print(summary(rows, a, skipped, time.time() - t0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
