"""Verify before flying: the tuned profile against the default one on other plants of the same distribution.

Both profiles run E1, E2 and E4 on plants 0..n-1 of (dist, verify seed) (a seed the tuning did not
use), the same plants for both.  Per experiment: the median and 90th percentile RMSE and the pass
rate over the plants that can hold depth, and on how many of them the tuned profile's RMSE is no
worse than the default's; overall the tuning's score.  The verdict: fly the tuned profile when its
score is no higher than the default's and it passes at least as many runs; else the default.
"""
from __future__ import annotations

import math

import numpy as np

from codegen.profile import Profile

from .core import EXPERIMENTS, evaluate, holdable, profile_ref, records_of, score

CHUNK = 10   # plants per batched task (fixed: the numbers do not depend on the worker count)


def _stats(recs: list[dict]) -> dict:
    r = np.array([x["rmse_m"] for x in recs], dtype=float)
    return {"median_rmse_m": float(np.median(r)) if r.size else None,
            "p90_rmse_m": float(np.percentile(r, 90)) if r.size else None,
            "pass_rate": float(np.mean([x["pass"] for x in recs])) if recs else None,
            "n_pass": int(sum(x["pass"] for x in recs))}


def verify(kind: str, tuned: Profile, default: Profile, dist, seed: int, n: int, classes=("feasible",),
           experiments=EXPERIMENTS, workers: int = 1, progress=None) -> dict:
    """The comparison on plants 0..n-1 of (dist, seed); JSON-ready."""
    same = tuned.sha256 == default.sha256
    profs = [tuned] if same else [tuned, default]
    results = evaluate(kind, profs, default, dist, seed, n, experiments, workers, group=2, chunk=CHUNK,
                       progress=progress)
    keep = holdable(results, experiments, classes)
    rt, rd = records_of(results, profile_ref(tuned)), records_of(results, profile_ref(default))
    by = lambda recs, e: sorted((r for r in recs if r["experiment"] == e and (r["plant"], e) in keep),  # noqa: E731
                                key=lambda r: r["plant"])
    out = {"seed": seed, "n": n, "classes": list(classes), "same_profile": same, "experiments": {}, "per_plant": {}}
    for e in experiments:
        t, d = by(rt, e), by(rd, e)
        pairs = [(a["plant"], b["rmse_m"], a["rmse_m"], b["pass"], a["pass"]) for a, b in zip(t, d)]
        out["experiments"][e] = {"plants": len(t), "tuned": _stats(t), "default": _stats(d),
                                 "tuned_no_worse": sum(1 for _, rd_, rt_, _, _ in pairs if rt_ <= rd_)}
        out["per_plant"][e] = [{"plant": p, "default_rmse_m": a, "tuned_rmse_m": b, "default_pass": pa,
                                "tuned_pass": pb} for p, a, b, pa, pb in pairs]
    st, sd = score(rt, keep), score(rd, keep)
    out["score"] = {"tuned": st, "default": sd}
    out["verdict"], out["why"] = verdict(out)
    return out


def verdict(v: dict) -> tuple[str, str]:
    """Which profile to fly and why, in one sentence with the numbers."""
    st, sd = v["score"]["tuned"], v["score"]["default"]
    if v["same_profile"]:
        return "default", ("no candidate scored better than the default gains on the training plants, so the tuned "
                           f"profile is the default one (score {sd['score']:.4f} m on the verification plants)")
    if st["runs"] == 0:
        return "default", "no verification plant can hold depth in the profile's band: nothing shows the tuned gains are better"
    pt = sum(x["tuned"]["n_pass"] for x in v["experiments"].values())
    pd = sum(x["default"]["n_pass"] for x in v["experiments"].values())
    runs = st["runs"]
    better = st["score"] <= sd["score"] and pt >= pd
    change = 100.0 * (st["score"] / sd["score"] - 1.0) if sd["score"] > 0 else 0.0
    txt = (f"on {v['n']} plants of the fit's distribution not used for tuning (seed {v['seed']}), the tuned profile "
           f"scores {st['score']:.4f} m against the default's {sd['score']:.4f} m ({change:+.1f} %; mean RMSE "
           f"{100 * st['rmse']:.2f} against {100 * sd['rmse']:.2f} cm) and passes {pt} of {runs} runs against {pd}")
    return ("tuned", txt) if better else ("default", txt)


def figure(v: dict, path) -> None:
    """Per experiment, each plant's RMSE with the tuned profile against the default's (below the diagonal:
    the tuned profile is better there)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exps = list(v["per_plant"])
    fig, axes = plt.subplots(1, len(exps), figsize=(4.2 * len(exps), 4.2), squeeze=False)
    for ax, e in zip(axes[0], exps):
        pts = v["per_plant"][e]
        x = np.array([p["default_rmse_m"] for p in pts]) * 100
        y = np.array([p["tuned_rmse_m"] for p in pts]) * 100
        if x.size:
            lo, hi = max(min(x.min(), y.min()) * 0.8, 1e-2), max(x.max(), y.max()) * 1.25
            ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8)
            ax.scatter(x, y, s=12, c=["tab:green" if b <= a else "tab:red" for a, b in zip(x, y)])
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(lo, hi)
            ax.set_ylim(lo, hi)
        s = v["experiments"][e]
        ax.set_title(f"{e.upper()}: tuned no worse on {s['tuned_no_worse']}/{s['plants']}")
        ax.set_xlabel("RMSE, default profile (cm)")
        ax.set_ylabel("RMSE, tuned profile (cm)")
    fig.suptitle("verification plants: tuned vs default (green: tuned no worse)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _cm(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f}"


def _pc(x) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def table_md(v: dict) -> list[str]:
    rows = ["| experiment | plants | median RMSE tuned / default (cm) | p90 RMSE tuned / default (cm) | pass tuned / "
            "default | tuned no worse |", "|---|---|---|---|---|---|"]
    for e, s in v["experiments"].items():
        t, d = s["tuned"], s["default"]
        rows.append(f"| {e.upper()} | {s['plants']} | {_cm(t['median_rmse_m'])} / {_cm(d['median_rmse_m'])} | "
                    f"{_cm(t['p90_rmse_m'])} / {_cm(d['p90_rmse_m'])} | {_pc(t['pass_rate'])} / {_pc(d['pass_rate'])} | "
                    f"{s['tuned_no_worse']}/{s['plants']} |")
    st, sd = v["score"]["tuned"], v["score"]["default"]
    rows.append(f"| score (all runs) | {st['runs']} runs | {st['score']:.4f} / {sd['score']:.4f} m | | fail share "
                f"{st['fail']:.3f} / {sd['fail']:.3f} | |")
    return rows
