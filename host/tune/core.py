"""The tuning of bench/tune.py as a library: grids, a budget, one score, the search on a distribution's plants.

A candidate is the base profile with some keys changed (`apply`).  Every candidate runs E1, E2 and E4
(120 s warm-up) on the first `n` plants a distribution file gives for `seed` (host.sweep's batched
runs, exact = sim), and is scored (lower is better, m):

    mean over the scored runs of the run's RMSE (capped at RMSE_CAP_M) + FAIL_PENALTY_M x (share failing
    the sweep's 4 cm pass test)

over the runs whose plant can hold depth in the profile's band (the sweep's feasibility class,
per experiment; E4 through its change).  `tune()` always scores the base profile as candidate 0, so
the winner scores at most the base profile's on the training plants; ties go to the lower index, and
a winner must beat the base profile's score by MIN_GAIN (2 %) to replace its gains.

The grids: bench/tune.py's for the bundled controllers (GRIDS, GRIDS_ROUND2), and for any law
module `law_grid`: each of its tunables at 2/3, 1 and 3/2 times the profile's value (inside its
box), and the estimator's bandwidth at 0.7, 1 and 1.4 times when the law reads it.  A grid with more
points than the budget allows is sampled (seeded, without replacement).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from codegen.profile import Profile, ProfileError, profile_from_dict

TRAIN_SEED = 7
N_TRAIN = 60          # bench/tune.py: plants drawn; the feasible ones (about 40 % of the default distribution) scored
BUDGET = 36           # candidates per controller
FAIL_PENALTY_M = 0.10
RMSE_CAP_M = 0.10     # a lost run counts as 10 cm (its failure is in the penalty)
EXPERIMENTS = ("e1", "e2", "e4")
#: a candidate replaces the default gains only when it scores this much lower (a fraction of the default's
#: score): smaller differences are within what other plants of the same distribution change
MIN_GAIN = 0.02
GROUP = 6             # candidates per batched task (fixed: the numbers do not depend on the worker count)

GRIDS = {
    "paper-abc": ("abc", "paper", {
        "units.length_unit_m": [1e-4, 5e-5, 3e-5],
        "estimator.bandwidth_hz": [0.3, 0.5, 0.7],
        "bounds.omega": [(20.0, 5.5), (17.5, 8.0)],
        "fuzzy.sets": [(0.1, 0.033), (0.3, 0.1)],
    }),
    "robust": ("abc", "robust", {
        "gains.gamma": [0.01, 0.015],
        "gains.lambda": [0.6, 0.75, 0.9],
        "extensions.trim_gamma": [0.007, 0.01, 0.014],
        "estimator.bandwidth_hz": [0.5, 0.7],
    }),
    "pid": ("pid", "paper", {
        "pid.kp_us_per_m": [450.0, 600.0, 900.0],
        "pid.ki_us_per_m_s": [200.0, 300.0],
        "pid.kd_us_s_per_m": [300.0, 400.0, 600.0],
        "estimator.bandwidth_hz": [0.5, 0.7],
    }),
    "ardusub": ("ardusub", "paper", {
        "ardusub.pos_p": [3.0, 5.0, 8.0],
        "ardusub.vel_p": [18.0, 27.0, 40.0],
        "ardusub.acc_i": [0.02, 0.05],
        "estimator.bandwidth_hz": [0.5, 0.7],
    }),
    # ADRC's observer is its estimator (it does not use [estimator]): omega_o is in its grid instead
    "adrc": ("law", "adrc", {
        "adrc.omega_o_rad_s": [3.0, 4.5, 6.0],
        "adrc.omega_c_rad_s": [1.2, 1.8, 2.4, 3.0],
        "adrc.b0_m_s2_per_us": [0.004, 0.0055, 0.0075],
    }),
}
#: round 2: every grid re-centred on its round-1 winner where that sat on an edge (same budget, same score)
GRIDS_ROUND2 = {
    "paper-abc": ("abc", "paper", {
        "units.length_unit_m": [7e-5, 5e-5, 4e-5],
        "estimator.bandwidth_hz": [0.5, 0.7, 0.9],
        "bounds.omega": [(20.0, 5.5), (22.5, 3.0)],
        "fuzzy.sets": [(0.1, 0.033), (0.3, 0.1)],
    }),
    "robust": ("abc", "robust", {
        "gains.gamma": [0.007, 0.01, 0.013],
        "gains.lambda": [0.8, 0.9, 1.05],
        "extensions.trim_gamma": [0.005, 0.007],
        "estimator.bandwidth_hz": [0.7, 0.9],
    }),
    "pid": ("pid", "paper", {
        "pid.kp_us_per_m": [500.0, 600.0, 750.0],
        "pid.ki_us_per_m_s": [250.0, 300.0, 400.0],
        "pid.kd_us_s_per_m": [350.0, 450.0],
        "estimator.bandwidth_hz": [0.7, 0.9],
    }),
    "ardusub": ("ardusub", "paper", {
        "ardusub.pos_p": [4.0, 5.0, 6.5],
        "ardusub.vel_p": [40.0, 55.0, 75.0],
        "ardusub.acc_i": [0.01, 0.02],
        "estimator.bandwidth_hz": [0.7, 0.9],
    }),
    "adrc": ("law", "adrc", {
        "adrc.omega_o_rad_s": [2.25, 3.0, 3.75],
        "adrc.omega_c_rad_s": [2.4, 3.0, 3.6, 4.2],
        "adrc.b0_m_s2_per_us": [0.003, 0.004, 0.005],
    }),
}
#: keys whose winner is shared by the profile's laws (one estimator per firmware): written from the robust ABC
SHARED = ("estimator.bandwidth_hz",)
#: the law each tunable controller name flies (`abcdepth tune --controller`), its float64 kind and bundled profile
TARGETS = {"paper-abc": ("abc", "abc", "paper"), "robust": ("abc", "abc", "robust"), "pid": ("pid", "pid", "pid"),
           "adrc": ("adrc", "law", "adrc"), "law": (None, "law", "pid")}


def apply(profile: Profile, combo: dict) -> Profile:
    """The profile with the candidate's keys set ("section.key" -> value; bench/tune.py's compound keys
    "bounds.omega" (omega1, omega2) and "fuzzy.sets" (outer centre, sigma) too).  ProfileError when the
    result is not a valid profile (e.g. a gain outside its [tunable] box)."""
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


def law_grid(profile: Profile) -> dict:
    """A grid for any law module: its tunables (the keys they are bound to) at 2/3, 1, 3/2 x the profile's
    value, kept inside their box; the estimator's bandwidth at 0.7, 1, 1.4 x when the law reads it (below
    a quarter of the loop rate, as the profile requires)."""
    from codegen.law.design import graph

    g = graph(profile, profile.law)
    grid: dict = {}
    for d in g.decls("tunable"):
        lo, hi = d.box
        vals = sorted({float(min(max(d.value * f, lo), hi)) for f in (2.0 / 3.0, 1.0, 1.5)})
        if len(vals) > 1:
            grid[d.key] = vals
    if ("estimator", "bandwidth_hz") in g.law.reads:
        f0 = profile.estimator_bandwidth_hz
        grid["estimator.bandwidth_hz"] = sorted({round(f0 * f, 6) for f in (0.7, 1.0, 1.4)
                                                 if f0 * f < profile.rate_hz / 4})
    return grid


def candidates(grid: dict, budget: int, seed: int) -> list[dict]:
    """Candidate 0 is the base profile ({}); then the grid's points, all of them when they fit the budget,
    else budget - 1 of them drawn without replacement (numpy PCG64 seeded with `seed`), in grid order."""
    pts = combos(grid) if grid else []
    if budget < 1:
        raise ProfileError("--budget must be >= 1")
    if len(pts) > budget - 1:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x7E4E])))
        keep = sorted(rng.choice(len(pts), size=budget - 1, replace=False).tolist())
        pts = [pts[i] for i in keep]
    return [{}] + pts


# ------------------------------------------------------------------ runs


def profile_ref(p: Profile) -> str:
    """The name a candidate's profile goes by in host.sweep's caches: its content's hash."""
    return f"tune-{p.sha256[:24]}"


def _task(args) -> dict:
    """One batched run (host.sweep.runner.run_chunk) of some profiles on one chunk of plants; in a worker
    process the profiles are rebuilt from their data."""
    kind, profs, band, dist, seed, n, chunk, exps, cid = args
    from host.sweep import runner
    from host.sweep.engine import EXPERIMENTS as EX

    for ref, raw, base in list(profs) + [band]:
        if ref not in runner._PROFILE_CACHE:
            runner._PROFILE_CACHE[ref] = profile_from_dict(raw, src=ref, base=base)
    spec = runner.SweepSpec(dist, seed, n, [(ref, kind, ref) for ref, _, _ in profs], [EX[e] for e in exps],
                            profile=band[0], chunk=chunk)
    return runner.run_chunk(spec, cid)


def evaluate(kind: str, profiles: list[Profile], band: Profile, dist, seed: int, n: int,
             experiments=EXPERIMENTS, workers: int = 1, group: int = GROUP, chunk: int | None = None,
             progress=None) -> list[dict]:
    """Run every profile (controller `kind`) on plants 0..n-1 of (dist, seed): a list of run_chunk results
    (their records name each profile by profile_ref).  Tasks are fixed groups of `group` profiles x chunks
    of `chunk` plants, whatever the number of workers (spawned processes), so the numbers are too."""
    chunk = n if chunk is None else chunk
    spec = lambda p: (profile_ref(p), p.raw, p.base)  # noqa: E731
    groups = [profiles[i:i + group] for i in range(0, len(profiles), group)]
    n_chunks = math.ceil(n / chunk)
    tasks = [(kind, [spec(p) for p in g], spec(band), dist, seed, n, chunk, tuple(experiments), c)
             for g in groups for c in range(n_chunks)]
    out = []
    if workers <= 1 or len(tasks) <= 1:
        from host.sweep import runner

        for p in list(profiles) + [band]:      # in this process: the profiles as they are (no second trace)
            runner._PROFILE_CACHE.setdefault(profile_ref(p), p)
        for i, t in enumerate(tasks):
            out.append(_task(t))
            if progress:
                progress(i + 1, len(tasks))
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=mp.get_context("spawn")) as ex:
        for i, r in enumerate(ex.map(_task, tasks)):
            out.append(r)
            if progress:
                progress(i + 1, len(tasks))
    return out


def holdable(results: list[dict], experiments, classes=("feasible",)) -> set:
    """(plant, experiment) pairs whose plant is in `classes` for that experiment (E4: through its change)."""
    return {(p["plant"], e) for r in results for p in r["plants"] for e in experiments
            if p.get(f"feasibility_{e}", p["feasibility"]) in classes}


def plants_in(dist, seed: int, n: int, band: Profile, experiments, classes) -> set:
    """holdable()'s pairs computed from the plants alone (no run): the sweep's feasibility in the profile's band."""
    from host.sweep.engine import EXPERIMENTS as EX
    from host.sweep.runmetrics import feasibility, feasibility_under

    lim = (band.u_cl, band.u_cr)
    out = set()
    for i in range(n):
        p = dist.plant(seed, i)
        cls = feasibility(p, lim)[0]
        for e in experiments:
            sc = EX[e].scenario
            if (feasibility_under(p, lim, sc)[0] if sc is not None else cls) in classes:
                out.add((i, e))
    return out


def score(records: list[dict], keep: set) -> dict:
    """The score of one controller's records over the kept (plant, experiment) runs."""
    recs = [r for r in records if (r["plant"], r["experiment"]) in keep]
    if not recs:
        return {"score": math.nan, "rmse": math.nan, "fail": math.nan, "osc": math.nan, "runs": 0}
    rm = sum(min(r["rmse_m"], RMSE_CAP_M) for r in recs) / len(recs)
    fail = sum(not r["pass"] for r in recs) / len(recs)
    osc = sum(bool(r["oscillating"]) for r in recs) / len(recs)   # printed, not scored
    return {"score": rm + FAIL_PENALTY_M * fail, "rmse": rm, "fail": fail, "osc": osc, "runs": len(recs)}


def records_of(results: list[dict], ref: str) -> list[dict]:
    return [r for res in results for r in res["records"] if r["controller"] == ref]


# ------------------------------------------------------------------ the search


@dataclass
class Candidate:
    index: int
    combo: dict
    profile: Profile | None
    status: str = "scored"            # or why it was left out
    result: dict = field(default_factory=dict)

    @property
    def score(self) -> float:
        return self.result.get("score", math.inf)


@dataclass
class Tuning:
    name: str
    kind: str
    base: Profile
    grid: dict
    candidates: list[Candidate]
    best: Candidate
    seed: int
    n: int
    budget: int
    classes: tuple
    n_holdable: int                   # training plants scored (any experiment)
    min_gain: float = 0.0

    @property
    def default(self) -> Candidate:
        return self.candidates[0]

    def edges(self) -> list[str]:
        """Notes on the winner's keys that sit on their grid's edge."""
        out = []
        for key, vals in self.grid.items():
            v = self.best.combo.get(key)
            if v is not None and len(vals) > 1 and v in (vals[0], vals[-1]):
                out.append(f"{key} = {v} sits on its grid's edge {list(vals)}")
        return out


def tune(name: str, kind: str, base: Profile, grid: dict, dist, n: int = N_TRAIN, seed: int = TRAIN_SEED,
         budget: int = BUDGET, workers: int = 1, experiments=EXPERIMENTS, classes=("feasible",),
         sample_seed: int | None = None, min_gain: float = MIN_GAIN, progress=None) -> Tuning:
    """Score the base profile and the grid's candidates (at most `budget` in all) on the first `n` plants of
    (dist, seed); the winner is the lowest score (ties: the lower index).  Candidates that are no valid
    profile are left out (their status says why).  The winner replaces the default gains (candidate 0) only
    when it scores at least `min_gain` (a fraction) lower; else the default is kept.  With no plant of
    `classes`, the marginal ones are scored too; with none of those either, ProfileError (before any run)."""
    cands = []
    seen: dict = {}
    for i, c in enumerate(candidates(grid, budget, seed if sample_seed is None else sample_seed)):
        try:
            p = apply(base, c) if c else base
        except ProfileError as exc:
            cands.append(Candidate(i, c, None, f"not a valid profile: {exc}"))
            continue
        if p.sha256 in seen:
            cands.append(Candidate(i, c, p, f"the same profile as candidate {seen[p.sha256]}"))
            continue
        seen[p.sha256] = i
        cands.append(Candidate(i, c, p))
    live = [c for c in cands if c.status == "scored"]
    used = tuple(classes)
    keep = plants_in(dist, seed, n, base, experiments, used)      # before any run: a refusal costs nothing
    if not keep and "marginal" not in used:
        used = used + ("marginal",)
        keep = plants_in(dist, seed, n, base, experiments, used)
    if not keep:
        raise ProfileError(f"tune: none of the {n} training plants (seed {seed}) can hold depth in the profile's band "
                           f"[{base.u_cl:g}, {base.u_cr:g}] µs (the sweep's feasibility): the thrust is too weak for "
                           "the buoyancy and disturbance; check the plant file, or widen the profile's saturation_us")
    results = evaluate(kind, [c.profile for c in live], base, dist, seed, n, experiments, workers, progress=progress)
    assert holdable(results, experiments, used) == keep
    for c in live:
        c.result = score(records_of(results, profile_ref(c.profile)), keep)
    best = min(live, key=lambda c: (c.score, c.index))
    if best.index != 0 and cands[0].status == "scored" and not best.score < (1.0 - min_gain) * cands[0].score:
        best = cands[0]     # not better by the margin: the default gains stay
    n_hold = len({p for p, _ in keep})
    return Tuning(name, kind, base, grid, cands, best, seed, n, budget, used, n_hold, min_gain)


def check_provable(profile: Profile, what: str) -> None:
    """The range analysis proves the profile (codegen.generate.render: what `abcdepth generate` does), or
    one line naming `what` and the analysis's reason."""
    from codegen.generate import render

    try:
        render(profile)
    except ValueError as exc:
        raise ProfileError(f"tune: {what} cannot be generated: the range analysis refuses it ({exc}); nothing "
                           "written") from None
