"""`abcdepth sweep`: the subcommand's arguments and its thin body over host.sweep.api."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from codegen.profile import ProfileError
from host.cli_args import number


def add_sweep_parser(sub, func) -> None:
    s = sub.add_parser("sweep", help="robustness sweep: controllers x random plants x experiments (docs/sweep.md)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g = s.add_argument_group("what to run")
    g.add_argument("--plants", default="default", help="distribution file: path or bundled name (host/plants/sweeps)")
    g.add_argument("--n", type=number(1, 1_000_000, integer=True), default=100, help="number of plants")
    g.add_argument("--seed", type=number(0, 2**63 - 1, integer=True), default=1, help="plant i is a function of (file, seed, i)")
    g.add_argument("--controllers", default="abc,abc-woc,pid,ardusub",
                   help="names sim --controller takes, comma separated; NAME@PROFILE uses another profile")
    g.add_argument("--experiments", default="e1,e2", help="e1, e2, e3, e4, e5 (a scheduled dive), comma separated")
    g.add_argument("--schedule", default=None, metavar="FILE",
                   help="one more experiment, 'schedule': this schedule ([[change]] tables) from its first depth")
    g.add_argument("--preview", action="store_true",
                   help="every experiment's schedule known ahead: the preview generator's plan (docs/preview.md)")
    g.add_argument("--profile", default="paper", help="profile of bare controller names and of the feasibility band")
    g.add_argument("--law", default=None, metavar="PATH", help="a law file of your own: the bare names' profile flies it")
    g.add_argument("--chunk", type=number(1, 100_000, integer=True), default=100,
                   help="plants per batch (part of the inputs: the same chunk gives the same bytes on any executor)")
    x = s.add_argument_group("execution")
    x.add_argument("--workers", type=number(1, 1024, integer=True), default=None, help="local processes (default: all cores)")
    x.add_argument("--dask", default=None, help="'local' (a LocalCluster of --workers processes) or a scheduler address")
    x.add_argument("--resume", action="store_true", help="continue the sweep in --out")
    o = s.add_argument_group("output")
    o.add_argument("--out", default=None, help="output directory (must be new or empty, unless --resume)")
    o.add_argument("--json", action="store_true", help="the summary as JSON on stdout")
    o.add_argument("--no-report", action="store_true", help="skip report.md and its figures")
    o.add_argument("--write-plant", nargs=2, metavar=("I", "FILE"), help="write plant I as a plant file and exit")
    s.set_defaults(func=func)


def build_spec(a):
    from .api import parse_controllers, parse_experiments
    from .dist import load_distribution
    from .runner import SweepSpec

    if a.n < 1:
        raise ProfileError("--n must be >= 1")
    if a.seed < 0:
        raise ProfileError("--seed must be >= 0")
    if a.chunk < 1:
        raise ProfileError("--chunk must be >= 1")
    dist = load_distribution(a.plants)
    from codegen.profile import load_profile_ref

    ref = a.profile
    if getattr(a, "law", None):
        law = Path(a.law)
        if law.suffix != ".py" or not law.is_file():
            raise ProfileError(f"--law {a.law}: no law file there; give the path of a .py law module (docs/laws.md)")
        ref = f"{a.profile}|law={law.resolve()}"
    load_profile_ref(ref)
    exps = parse_experiments(a.experiments)
    if getattr(a, "schedule", None):
        from host import preview as pv
        from host.experiments import schedule_duration

        from .engine import Experiment

        own = pv.load_schedule(a.schedule)
        exps.append(Experiment("schedule", (own[0].depth,), [(c.t, c.depth, c.ramp) for c in own],
                               schedule_duration(own)))
    preview = bool(getattr(a, "preview", False))
    if preview:
        import dataclasses

        exps = [dataclasses.replace(e, preview=True) for e in exps]
    if preview or getattr(a, "schedule", None):
        from host import preview as pv

        for _, _, r in parse_controllers(a.controllers, ref):    # a bad [preview] or schedule: one line, no output
            prof = load_profile_ref(r)
            env = pv.envelope(prof, dist.base)
            for e in exps:
                if e.planned:
                    for z0 in e.z0s:
                        pv.check(pv.from_pairs(e.schedule), prof, env, z0)
    return SweepSpec(dist, a.seed, a.n, parse_controllers(a.controllers, ref), exps,
                     profile=ref, chunk=a.chunk, preview=preview)


def _remove_started(out: Path, fresh: bool) -> None:
    """Remove what a failed new sweep wrote: the directory it made, or what it put into the empty one given
    (never called for a directory that held anything before the sweep)."""
    import shutil

    if fresh:
        shutil.rmtree(out, ignore_errors=True)
    elif out.is_dir():
        for p in out.iterdir():
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def run(a) -> int:
    from codegen.errors import require_extra

    from .api import run_sweep, write_plant

    require_extra("sweep", "tqdm", what="sweep")

    spec = build_spec(a)
    if a.write_plant:
        try:
            i = int(a.write_plant[0])
        except ValueError:
            raise ProfileError(f"--write-plant {a.write_plant[0]!r}: give a plant index, e.g. --write-plant 17 plant.toml")
        if i < 0:
            raise ProfileError("--write-plant: the plant index must be >= 0")
        write_plant(spec, i, Path(a.write_plant[1]))
        print(f"wrote plant {i} to {a.write_plant[1]}", file=sys.stderr)
        return 0
    if a.out is None:
        raise ProfileError("--out DIR is required for a sweep (a new or empty directory)")
    workers = a.workers if a.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ProfileError("--workers must be >= 1")
    if a.dask and a.workers is None:
        workers = os.cpu_count() or 1
    if a.dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ProfileError("--dask needs dask[distributed]: pip install 'abc-depth[sweep]'") from None
    spec.dist.plant_dict(spec.seed, 0)   # ranges that give no valid plant: one line before any output
    if a.dask and a.dask not in ("local", "local-threads"):
        from .runner import check_scheduler

        check_scheduler(a.dask)
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    out = Path(a.out)
    fresh = not out.exists()
    was_empty = out.is_dir() and not any(out.iterdir())   # only then is everything in it this sweep's
    try:
        summ, interrupted = run_sweep(spec, out, workers=workers, dask=a.dask, resume=a.resume,
                                      progress=True, report=not a.no_report)
    except Exception:
        if not a.resume and (fresh or was_empty):
            _remove_started(out, fresh)   # a new sweep that failed leaves nothing behind
        raise
    if a.json:
        print(json.dumps(summ, indent=1, allow_nan=False))
    if interrupted:
        print(f"sweep: interrupted; {summ['n']} of {spec.n} plants finished, written to {a.out} "
              "(runs.csv, summary.json say so); continue with --resume", file=sys.stderr)
        return 130
    def pc(x):
        return "–" if x is None else f"{x * 100:.0f} %"

    parts = [f"{k} " + "/".join(f"{e} {pc(m['pass_rate_feasible'])}" for e, m in v.items())
             for k, v in summ["controllers"].items()]
    print(f"sweep: {summ['n']} plants ({summ['n_feasible']} feasible); pass on feasible: " + ", ".join(parts)
          + f"; outputs in {a.out}", file=sys.stderr)
    return 0
