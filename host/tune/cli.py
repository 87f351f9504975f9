"""`abcdepth tune`: a law's gains tuned on plants drawn from a calibration's distribution, verified, written.

    abcdepth tune --plant out/cal/plant.toml --controller pid --out out/tune
    abcdepth tune --plant fitted.toml --dist plant_dist.toml --controller robust --budget 24 --out out/tune
    abcdepth tune --plant fitted.toml --law my_law.py --profile pid --out out/tune

Writes OUT/profile.toml (the tuned gains, the fitted dead-zone), OUT/default_profile.toml (the
profile's own gains, the fitted dead-zone: what calibrate alone gives), OUT/report.md (which to fly
and why), OUT/verify.png, OUT/tune.json.  docs/calibration.md, "Tuning for the fitted plant".
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from codegen.profile import Profile, ProfileError, load_profile
from host.cli_args import check_output, dumps, number

from . import core
from . import verify as vf

VERIFY_N = 40


def add_tune_args(g, standalone: bool = True) -> None:
    """The tuning's options (shared by `abcdepth tune` and `abcdepth calibrate --tune`)."""
    names = ", ".join(core.TARGETS)
    g.add_argument("--controller", default=None, help=f"the law to tune: {names} (law: the --law file)"
                   + ("" if standalone else "; default: the --profile's own law"))
    g.add_argument("--budget", type=number(1, 10_000, integer=True), default=core.BUDGET,
                   help="candidates scored, the default gains included (a larger grid is sampled, seeded)")
    g.add_argument("--tune-n", type=number(1, 100_000, integer=True), default=24,
                   help="training plants drawn from the distribution (those that can hold depth are scored)")
    g.add_argument("--tune-seed", type=number(0, 2**63 - 1, integer=True), default=core.TRAIN_SEED,
                   help="training plants' seed (and the budget's sample of the grid)")
    g.add_argument("--verify-n", type=number(1, 100_000, integer=True), default=VERIFY_N,
                   help="verification plants (seed: --tune-seed + 1), tuned against default")
    g.add_argument("--min-gain", type=number(0.0, 0.99), default=core.MIN_GAIN,
                   help="the winner replaces the default gains only if it scores this fraction lower on the training plants")
    g.add_argument("--grid", action="append", default=None, metavar="SECTION.KEY=V1,V2,...",
                   help="tune these profile keys over these values instead of the controller's grid (repeatable)")
    g.add_argument("--workers", type=number(1, 1024, integer=True), default=None,
                   help="local processes (default: all cores)")


def add_tune_parser(sub) -> None:
    t = sub.add_parser("tune", help="tune a law's gains on the fit's distribution, verify against the default, "
                                    "write the profile", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--plant", required=True, help="the fitted plant file (abcdepth calibrate's plant.toml): its "
                                                  "dead-zone goes into the profile")
    t.add_argument("--dist", default=None, help="distribution file of the fit's uncertainty (default: plant_dist.toml "
                                                "beside --plant, else the fitted plant alone)")
    t.add_argument("--profile", default=None, help="the profile to start from (default: the controller's bundled one)")
    t.add_argument("--law", default=None, metavar="PATH", help="a law file of your own (docs/laws.md): --controller law")
    add_tune_args(t)
    t.add_argument("--out", required=True, help="output directory (profile.toml, default_profile.toml, report.md, "
                                                "verify.png, tune.json)")
    t.add_argument("--json", action="store_true", help="the outcome as JSON on stdout")
    t.set_defaults(func=cmd_tune)


def parse_grid(items, profile: Profile) -> dict:
    """--grid SECTION.KEY=V1,V2 ... -> {key: [values]}; one line naming the item and the fix otherwise."""
    grid: dict = {}
    for it in items:
        key, sep, vals = it.partition("=")
        sec, dot, k = key.strip().partition(".")
        if not sep or not dot or not vals:
            raise ProfileError(f"--grid {it!r}: write SECTION.KEY=V1,V2,... (e.g. pid.kp_us_per_m=500,600,750)")
        cur = profile.raw.get(sec)
        if not isinstance(cur, dict) or k not in cur or not isinstance(cur[k], (int, float)) or isinstance(cur[k], bool):
            raise ProfileError(f"--grid {it!r}: [{sec}] {k} is not a number in the profile {profile.source or profile.name}; "
                               "give a numeric key the profile has (e.g. pid.kp_us_per_m)")
        try:
            xs = [float(v) for v in vals.split(",")]
        except ValueError:
            raise ProfileError(f"--grid {it!r}: the values must be numbers separated by commas") from None
        if not all(math.isfinite(x) for x in xs):
            raise ProfileError(f"--grid {it!r}: the values must be finite numbers")
        grid[f"{sec}.{k}"] = sorted(set(xs))
    return grid


@dataclass
class Outcome:
    controller: str
    tuning: core.Tuning
    tuned: Profile
    default: Profile
    verify: dict
    plant_name: str
    dist_src: str


def resolve_target(controller: str | None, profile: str | None, law: str | None, base_profile: Profile | None = None):
    """(name, kind, profile, grid) for --controller/--profile/--law; one line for a combination that cannot be tuned."""
    from host.cli import with_law

    if law and controller not in (None, "law"):
        raise ProfileError(f"--law {law} is tuned as --controller law (not {controller})")
    if controller is None:
        if law:
            controller = "law"
        elif base_profile is not None:
            controller = ("law" if base_profile.law_path else {"abc": "robust" if base_profile.extended else "paper-abc"}
                          .get(base_profile.controller, base_profile.controller))
        else:
            raise ProfileError(f"give --controller NAME, one of: {', '.join(core.TARGETS)} (law: with --law PATH)")
    if controller == "ardusub":
        raise ProfileError("--controller ardusub: the ArduSub-style cascade is a float64 baseline that is never generated "
                           f"into C, so there is no profile to fly; tune one of: {', '.join(core.TARGETS)}")
    if controller not in core.TARGETS:
        raise ProfileError(f"--controller {controller!r} unknown; tune one of: {', '.join(core.TARGETS)}")
    law_name, kind, bundled = core.TARGETS[controller]
    if base_profile is None:
        base_profile = with_law(load_profile(profile or bundled), law)
    if controller == "law" and not base_profile.law_path:
        raise ProfileError("--controller law tunes a law file: give --law PATH (docs/laws.md)")
    if law_name is not None and base_profile.law != law_name:
        raise ProfileError(f"--profile {base_profile.source or base_profile.name} flies the law {base_profile.law!r}, but "
                           f"--controller {controller} tunes {law_name!r}: give a profile with controller = "
                           f"\"{law_name}\" (e.g. --profile {bundled})")
    grid = core.GRIDS_ROUND2[controller][2] if controller in core.GRIDS_ROUND2 else core.law_grid(base_profile)
    return controller, kind, base_profile, grid


def run_tune(plant, dist, dist_src: str, controller: str | None, profile: Profile, grid_items, budget: int, n: int,
             seed: int, verify_n: int, workers: int, law: str | None = None, progress=None,
             min_gain: float = core.MIN_GAIN) -> Outcome:
    """Tune `profile`'s law for the fitted `plant` on `dist` and verify; ProfileError (nothing written) when the
    default or the winner cannot be generated, or no training plant can hold depth."""
    from host.calibrate.api import fitted_profile

    name, kind, base, grid = resolve_target(controller, None, law, base_profile=profile)
    if grid_items:
        grid = parse_grid(grid_items, base)
    if not grid:
        raise ProfileError(f"tune: the law {base.law!r} has no tunable gain and reads no estimator bandwidth: nothing to "
                           "tune; give --grid SECTION.KEY=V1,V2,...")
    if not base.u_cl < round(plant.u_l, 2) < 0.0 < round(plant.u_r, 2) < base.u_cr:
        raise ProfileError(f"--plant {plant.name}: its dead-zone [{plant.u_l:g}, {plant.u_r:g}] µs does not lie inside the "
                           f"profile's [thruster] saturation_us [{base.u_cl:g}, {base.u_cr:g}]; widen saturation_us in "
                           "the profile (--profile) or check the plant file")
    try:
        default = fitted_profile(base, plant.u_l, plant.u_r)
    except ProfileError as exc:
        raise ProfileError(f"--plant {plant.name}: its dead-zone [{plant.u_l:g}, {plant.u_r:g}] µs does not fit the "
                           f"profile: {exc}") from None
    core.check_provable(default, f"the default profile with the fitted dead-zone ({base.source or base.name})")
    say = (lambda msg: print(msg, file=progress)) if progress else (lambda msg: None)
    head = f"tune: {name}, up to {budget} candidates on {n} plants of {dist_src} (seed {seed}), E1, E2, E4: batch"
    tuning = core.tune(name, kind, default, grid, dist, n=n, seed=seed, budget=budget, workers=workers, min_gain=min_gain,
                       progress=(lambda i, m: say(f"{head} {i}/{m} done")) if progress else None)
    best = tuning.best
    tuned = best.profile
    if best.index != 0:
        data = dict(tuned.raw)
        data["name"] = (default.name[:58] + "-tuned")
        from codegen.profile import profile_from_dict

        tuned = profile_from_dict(data, src=f"{default.name} tuned", base=tuned.base)
        core.check_provable(tuned, f"the winner {best.combo} (score {best.score:.4f} m)")
    say(f"tune: verifying on {verify_n} other plants (seed {seed + 1})")
    v = vf.verify(kind, tuned, default, dist, seed + 1, verify_n, classes=tuning.classes, workers=workers)
    return Outcome(name, tuning, tuned, default, v, plant.name, dist_src)


def load_dist_for(plant_path: Path, dist_arg: str | None, plant_dict: dict):
    """The --dist file; else plant_dist.toml beside the plant file; else the fitted plant alone (every value
    fixed: the plants differ only in their noise and disturbance phases)."""
    from host.sweep.dist import Distribution, load_distribution

    if dist_arg is not None:
        return load_distribution(dist_arg), Path(dist_arg).name
    beside = plant_path.parent / "plant_dist.toml"
    if plant_path.is_file() and beside.is_file():
        return load_distribution(beside), beside.name
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in plant_dict.items()}
    d["name"] = f"{plant_dict.get('name', 'plant')}-fixed"
    d.get("environment", {}).pop("seed", None)
    return Distribution(d, f"the plant file {plant_path.name} alone"), f"{plant_path.name} alone"


def _workers(a) -> int:
    return a.workers if a.workers is not None else (os.cpu_count() or 1)


def cmd_tune(a) -> int:
    from host.plant import PLANT_DIR, load_plant
    from codegen.profile import read_toml, resolve
    from host.cli import with_law

    check_output(a.out, "--out", is_dir=True)
    name, _, base, _ = resolve_target(a.controller, a.profile, a.law)
    path = resolve(a.plant, PLANT_DIR, "plant")
    plant = load_plant(path)
    dist, dist_src = load_dist_for(Path(path), a.dist, read_toml(path, "plant"))
    dist.plant_dict(a.tune_seed, 0)     # a distribution that gives no valid plant: one line before any run
    out = run_tune(plant, dist, dist_src, name, base, a.grid, a.budget, a.tune_n, a.tune_seed, a.verify_n,
                   _workers(a), law=None, progress=sys.stderr, min_gain=a.min_gain)
    paths = write_outputs(Path(a.out), out, f"plant file {Path(path).name}")
    summary_line(out, paths)
    if a.json:
        print(dumps(outcome_json(out)))
    return 0


def summary_line(out: Outcome, paths: dict) -> None:
    t, v = out.tuning, out.verify
    print(f"tune: {out.controller}: {'default gains kept' if t.best.index == 0 else t.best.combo}; training score "
          f"{t.best.score:.4f} m (default {t.default.score:.4f}); verdict: fly the {v['verdict']} profile; report: "
          f"{paths['report']}", file=sys.stderr)


def outcome_json(out: Outcome) -> dict:
    t = out.tuning
    v = {k: val for k, val in out.verify.items() if k != "per_plant"}
    return {"controller": out.controller, "plant": out.plant_name, "distribution": out.dist_src,
            "budget": t.budget, "train_seed": t.seed, "train_n": t.n, "train_scored_plants": t.n_holdable,
            "classes": list(t.classes), "grid": {k: [list(x) if isinstance(x, tuple) else x for x in vals]
                                                 for k, vals in t.grid.items()},
            "best": {k: (list(x) if isinstance(x, tuple) else x) for k, x in t.best.combo.items()},
            "best_index": t.best.index, "train": {"tuned": t.best.result, "default": t.default.result},
            "candidates": [{"index": c.index, "combo": {k: (list(x) if isinstance(x, tuple) else x)
                                                         for k, x in c.combo.items()},
                            "status": c.status, **c.result} for c in t.candidates],
            "edges": t.edges(), "verify": v, "verdict": out.verify["verdict"], "why": out.verify["why"]}


def _profile_data(p: Profile, out_dir: Path) -> dict:
    """The profile's data as a file in out_dir says it: a law file's path relative to that directory."""
    data = dict(p.raw)
    if p.law_path:
        data["law"] = os.path.relpath(p.law_path, out_dir.resolve())
    return data


def write_outputs(out: Path, o: Outcome, source: str) -> dict:
    """profile.toml, default_profile.toml, report.md, verify.png, tune.json into `out`, made in a temporary
    directory beside it and moved in only when all exist."""
    import shutil

    from host.calibrate.report import profile_toml

    names = {"profile": "profile.toml", "default": "default_profile.toml", "report": "report.md",
             "figure": "verify.png", "json": "tune.json"}
    out = Path(out)
    tmp = out.parent / f".{out.name}.{os.getpid()}.tune.part"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        p = {k: tmp / v for k, v in names.items()}
        t = o.tuning
        what = "default gains (no candidate scored better)" if t.best.index == 0 else f"tuned gains {t.best.combo}"
        p["profile"].write_text(profile_toml(_profile_data(o.tuned, out), f"abcdepth tune ({source}, {o.dist_src}): "
                                             f"{what}, the fitted dead-zone"))
        p["default"].write_text(profile_toml(_profile_data(o.default, out), f"{o.default.source or o.default.name}: "
                                             f"its own gains, the fitted dead-zone ({source})"))
        vf.figure(o.verify, p["figure"])
        p["report"].write_text(report_md(o, source))
        p["json"].write_text(dumps(outcome_json(o)) + "\n")
        out.mkdir(parents=True, exist_ok=True)
        for v in names.values():
            os.replace(tmp / v, out / v)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {k: out / v for k, v in names.items()}


def report_md(o: Outcome, source: str) -> str:
    t, v = o.tuning, o.verify
    fly = "profile.toml" if v["verdict"] == "tuned" else "default_profile.toml"
    lines = [f"# Tuning for the fitted plant: {o.controller}", "",
             f"**Fly `{fly}`**: {v['why']}.", "",
             f"- fitted plant: {o.plant_name} ({source}); plants drawn from: {o.dist_src}",
             f"- base profile: {t.base.source or t.base.name} (the fitted dead-zone [{t.base.u_l:g}, {t.base.u_r:g}] µs)",
             f"- candidates: {sum(c.status == 'scored' for c in t.candidates)} scored of {len(t.candidates)} (budget "
             f"{t.budget}; candidate 0 = the default gains); training plants: {t.n} drawn (seed {t.seed}), "
             f"{t.n_holdable} scored ({' or '.join(t.classes)}); experiments E1, E2, E4 with the 120 s warm-up",
             f"- score = mean RMSE (each run capped at {100 * core.RMSE_CAP_M:g} cm) + {core.FAIL_PENALTY_M:g} m x the "
             "share of runs failing the sweep's 4 cm pass test (bench/tune.py's)", "",
             "## Gains", "", "| key | default | tuned |", "|---|---|---|"]
    for key in t.grid:
        dv = _value(t.base, key)
        tv = t.best.combo.get(key, dv)
        lines.append(f"| {key} | {dv} | {tv} |")
    lines += ["", "## Training (best 8)", "", "| candidate | score (m) | mean RMSE (cm) | fail share | oscillating | "
              "keys |", "|---|---|---|---|---|---|"]
    ranked = sorted((c for c in t.candidates if c.status == "scored"), key=lambda c: (c.score, c.index))
    for c in ranked[:8]:
        r = c.result
        lines.append(f"| {c.index}{' (default)' if c.index == 0 else ''} | {r['score']:.5f} | {100 * r['rmse']:.3f} | "
                     f"{r['fail']:.3f} | {r['osc']:.3f} | {c.combo or 'default gains'} |")
    left = [c for c in t.candidates if c.status != "scored"]
    if left:
        lines += ["", f"Left out: {len(left)} candidates (" + "; ".join(f"{c.index}: {c.status}" for c in left[:5])
                  + (" ..." if len(left) > 5 else "") + ")."]
    for note in t.edges():
        lines.append(f"\nNote: {note}.")
    lines += ["", f"## Verification: {v['n']} other plants (seed {v['seed']}), the same plants for both", ""]
    lines += vf.table_md(v)
    lines += ["", "![per plant RMSE, tuned against default](verify.png)", "",
              "Both profiles pass the range analysis (`abcdepth generate --profile profile.toml` works as for any profile).",
              ""]
    return "\n".join(lines)


def _value(p: Profile, key: str):
    sec, k = key.split(".")
    if key == "bounds.omega":
        return (p.raw["bounds"]["omega1"], p.raw["bounds"]["omega2"])
    if key == "fuzzy.sets":
        return (p.raw["fuzzy"]["centres"][0][-1], p.raw["fuzzy"]["widths"][0])
    v = p.raw.get(sec, {}).get(k)
    if v is None:       # a key the law reads with a default of its own (L.tunable(..., default=))
        from codegen.law.design import graph

        v = next((d.value for d in graph(p, p.law).decls("tunable") if d.key == key), None)
    return v
