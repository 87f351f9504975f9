"""Calibration under disturbance and thrust drift (issue 28): the fit and its 95 % intervals on many plants.

Plants: drawn from the sweep's default distribution (host/plants/sweeps/default.toml) with, on top,
a periodic disturbance of amplitude uniform in [0, --dist-max] N and period uniform in
--dist-period, and a slow variation of both thrust slopes of relative amplitude uniform in
[0, --gain-var-max] and period uniform in --gain-period (the plant file's [environment]
disturbance_n, disturbance_period_s and [thruster] gain_variation, gain_variation_period_s).
Plants the sweep calls infeasible (their thrust cannot hold depth against buoyancy and
disturbance inside the band: host/sweep/runmetrics.py feasibility) cannot be calibrated (the
procedure aborts) and are drawn past: the study takes the first --n plants that are not, and
says how many it passed over.

One simulated calibration per plant (the paper profile, host/calibrate), then against the truth:
the dead-zone edges (µs), the slopes (per cent of the plant's mean slope, its nominal value), and
whether each 95 % interval contains the true value.  A plant whose fit is refused or whose run
aborts counts as a miss for every parameter.

    .venv/bin/python bench/calib_bench.py [--n 100] [--seed 2028] [--jobs 2] [--markdown]
        [--dist-max 0.5] [--dist-period 15 60] [--gain-var-max 0.15] [--gain-period 60 180]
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

from codegen import calibration as cal  # noqa: E402
from codegen.profile import load_profile  # noqa: E402
from host.sweep.runmetrics import feasibility  # noqa: E402

PARAMS = ("u_l", "u_r", "g_l", "g_r")
OTHER = ("B", "d_l", "d_q", "tau")
TARGET = {"u_l": 2.0, "u_r": 2.0, "g_l": 8.0, "g_r": 8.0}
UNIT = {"u_l": "µs", "u_r": "µs", "g_l": "%", "g_r": "%", "B": "N", "d_l": "%", "d_q": "%", "tau": "%"}


def distribution(dist_max, dist_period, gain_var_max, gain_period):
    from host.calibrate.api import disturbed_distribution

    return disturbed_distribution(dist_max, dist_period, gain_var_max, gain_period)


def truth(pl) -> dict:
    return {"u_l": pl.u_l, "u_r": pl.u_r, "g_l": pl.g_l, "g_r": pl.g_r, "B": pl.buoyancy, "d_l": pl.d_lin,
            "d_q": pl.d_quad, "tau": pl.tau}


def one(job) -> dict:
    """Calibrate plant i; its errors and whether each interval holds the truth."""
    from host.calibrate.api import calibrate_plant

    args, i = job
    import host.calibrate.fit as fitmod

    for k, v in args["fit"].items():       # --fit: a study of the fit's constants (development only)
        setattr(fitmod, k, type(getattr(fitmod, k))(v))
    prof = load_profile(args["profile"])
    pl = distribution(args["dist_max"], args["dist_period"], args["gain_var_max"], args["gain_period"]).plant(args["seed"], i)
    row = {"i": i, "plant": pl.name, "class": feasibility(pl, cal.band(prof))[0], "dist": pl.dist,
           "dist_period": pl.dist_period, "gain_var": pl.gain_var, "gain_period": pl.gain_period}
    if row["class"] == "infeasible":
        return row
    t0 = time.time()
    try:
        res = calibrate_plant(prof, pl)
    except Exception as exc:  # noqa: BLE001 - the bench reports every refusal and abort
        row["error"] = str(exc).splitlines()[0][:110]
        return row
    row["wall"] = time.time() - t0
    return fit_row(row, res, pl)


def fit_row(row: dict, res, pl) -> dict:
    """The row's errors of a calibration `res` of plant `pl`, and whether each interval holds the truth."""
    f, tr = res.fit, truth(pl)
    for n in PARAMS + OTHER:
        v = f.tau if n == "tau" else f.value(n)
        row[n] = v - tr[n] if n in ("u_l", "u_r", "B") else 100.0 * (v / tr[n] - 1.0)
        lo, hi = f.ci[n]
        row[n + "_in"] = bool(lo <= tr[n] <= hi) if (n != "tau" or f.tau_identified) else None
        row[n + "_half"] = 0.5 * (hi - lo) if n in ("u_l", "u_r", "B") else 50.0 * (hi - lo) / abs(v)
    # the slopes' mean over this run (what a run can see of a slow variation), against the same intervals
    from host.plant import Plant

    slopes = [Plant(pl).slopes(t) for t in res.record.t]
    for k, n in ((0, "g_l"), (1, "g_r")):
        m = sum(s[k] for s in slopes) / len(slopes)
        row[n + "_run"] = 100.0 * (f.value(n) / m - 1.0)
        row[n + "_run_in"] = bool(f.ci[n][0] <= m <= f.ci[n][1])
    row.update(duration=res.record.duration_s, recoveries=res.recoveries, period_fit=f.disturbance["period_s"],
               amp_fit=f.disturbance["amplitude_n"])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="plants that are not infeasible")
    ap.add_argument("--seed", type=int, default=2028)
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dist-max", type=float, default=0.5)
    ap.add_argument("--dist-period", type=float, nargs=2, default=(15.0, 60.0))
    ap.add_argument("--gain-var-max", type=float, default=0.15)
    ap.add_argument("--gain-period", type=float, nargs=2, default=(60.0, 180.0))
    ap.add_argument("--markdown", action="store_true", help="the table only, as in docs/results.md")
    ap.add_argument("--fit", action="append", default=[], metavar="NAME=VALUE",
                    help="a host/calibrate/fit.py constant for this study only (development)")
    a = ap.parse_args(argv)
    args = {"seed": a.seed, "profile": a.profile, "dist_max": a.dist_max, "dist_period": tuple(a.dist_period),
            "gain_var_max": a.gain_var_max, "gain_period": tuple(a.gain_period),
            "fit": {k: float(v) for k, v in (x.split("=", 1) for x in a.fit)}}
    prof = load_profile(a.profile)
    dist = distribution(a.dist_max, a.dist_period, a.gain_var_max, a.gain_period)
    idx, skipped, i = [], 0, 0
    while len(idx) < a.n:          # the first n plants that are not infeasible (cheap: no simulation)
        if feasibility(dist.plant(a.seed, i), cal.band(prof))[0] == "infeasible":
            skipped += 1
        else:
            idx.append(i)
        i += 1
    t0 = time.time()
    jobs = [(args, i) for i in idx]
    if a.jobs > 1:
        from multiprocessing import Pool

        with Pool(a.jobs) as pool:
            rows = []
            for r in pool.imap(one, jobs):
                rows.append(r)
                print(_line(r), file=sys.stderr, flush=True)
    else:
        rows = []
        for j in jobs:
            rows.append(one(j))
            print(_line(rows[-1]), file=sys.stderr, flush=True)
    wall = time.time() - t0
    print(summary(rows, a, skipped, wall))
    return 0


def _line(r) -> str:
    head = (f"{r['plant']:<22s} {r['class']:<9s} d {r['dist']:.2f} N / {r['dist_period']:4.0f} s, "
            f"g {100 * r['gain_var']:4.1f} % / {r['gain_period']:4.0f} s")
    if "error" in r:
        return f"{head}  REFUSED/ABORTED: {r['error']}"
    e = " ".join(f"{n} {r[n]:+6.2f}{'' if r[n + '_in'] else '!'}" for n in PARAMS)
    return f"{head}  {e}  {r['duration']:5.1f} s, {r['recoveries']} rec, fitted period {r['period_fit'] or 0:5.1f} s"


def summary(rows, a, skipped, wall) -> str:
    done = [r for r in rows if "error" not in r]
    bad = [r for r in rows if "error" in r]
    N = len(rows)
    out = [f"{N} plants (seed {a.seed}; disturbance up to {a.dist_max:g} N, period {a.dist_period[0]:g}-"
           f"{a.dist_period[1]:g} s; slope variation up to {100 * a.gain_var_max:g} %, period {a.gain_period[0]:g}-"
           f"{a.gain_period[1]:g} s); {skipped} infeasible ones passed over; {len(done)} calibrated, {len(bad)} "
           f"refused or aborted (counted as misses); {wall:.0f} s with {a.jobs} jobs", "",
           "| parameter | target | median abs error | 90th percentile | worst | within target | 95 % interval holds the truth | median interval half-width |",
           "|---|---|---|---|---|---|---|---|"]
    for n in PARAMS + OTHER:
        v = sorted(abs(r[n]) for r in done)
        if not v:
            break
        tgt = TARGET.get(n)
        within = "" if tgt is None else f"{sum(x <= tgt for x in v)}/{N}"
        ins = [r[n + "_in"] for r in done if r[n + "_in"] is not None]
        cover = f"{sum(ins)}/{N}" + (f" ({N - len(bad) - len(ins)} not identified)" if len(ins) < len(done) else "")
        half = statistics.median(r[n + "_half"] for r in done)
        p90 = v[min(len(v) - 1, int(0.9 * len(v)))]
        out.append(f"| {n} | {'—' if tgt is None else f'{tgt:g} {UNIT[n]}'} | {statistics.median(v):.3g} {UNIT[n]} | "
                   f"{p90:.3g} {UNIT[n]} | {v[-1]:.3g} {UNIT[n]} | {within} | {cover} | {half:.3g} {UNIT[n]} |")
    if done:
        for n in ("g_l", "g_r"):
            v = sorted(abs(r[n + "_run"]) for r in done)
            out.append(f"\n{n} against its mean over the run (the variation's part a run sees): median abs error "
                       f"{statistics.median(v):.3g} %, worst {v[-1]:.3g} %; the interval holds it on "
                       f"{sum(r[n + '_run_in'] for r in done)}/{N}")
        d = [r["duration"] for r in done]
        out.append(f"\nrun duration: median {statistics.median(d):.0f} s, longest {max(d):.0f} s; recoveries: median "
                   f"{statistics.median(r['recoveries'] for r in done):.0f}; fit: median "
                   f"{statistics.median(r['wall'] for r in done):.1f} s of wall time per plant")
        per = [abs(r["period_fit"] / r["dist_period"] - 1) for r in done if r["dist"] >= 0.1 and r["period_fit"]]
        if per:
            out.append(f"disturbance period (plants with >= 0.1 N): fitted within 5 % on {sum(x <= 0.05 for x in per)}/"
                       f"{len(per)}")
    for r in bad:
        out.append(f"- {r['plant']} ({r['class']}): {r['error']}")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
