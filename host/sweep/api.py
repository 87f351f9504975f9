"""run_sweep: one sweep into an output directory, with resume and a clean stop on Ctrl-C.

DIR/sweep.json     the inputs (a later --resume must match them)
DIR/.chunks/       one JSON per finished chunk
DIR/runs.csv       one row per run window, the plant's drawn parameters in its columns
DIR/summary.json   the summary (summary.summarize)
DIR/report.md      the report and DIR/img/*.png
Every file is written to a temporary name and renamed; the directory is checked before work starts.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from codegen.profile import ProfileError, resolve

from .engine import EXPERIMENTS
from .runner import SweepSpec, execute, prebuild, write_json_atomic
from .summary import runs_csv, summarize


def parse_controllers(text: str, profile: str) -> list[tuple[str, str, str]]:
    """'abc,pid,c@paper' -> [(key, kind, profile ref)]; a bare name takes `profile`."""
    from codegen.profile import PROFILE_DIR
    from host.controllers import FIRMWARE, NAMES

    out = []
    for item in [x.strip() for x in text.split(",") if x.strip()]:
        kind, _, ref = item.partition("@")
        if kind not in NAMES or kind in FIRMWARE:
            raise ProfileError(f"--controllers {item!r}: unknown controller {kind!r}; use names sim --controller takes: "
                               f"{', '.join(n for n in NAMES if n not in FIRMWARE)}")
        if "@" in item and not ref:
            raise ProfileError(f"--controllers {item!r}: give a profile after @ (a path or bundled name), e.g. {kind}@paper")
        ref = ref or profile
        resolve(ref.partition("|law=")[0], PROFILE_DIR, "profile")  # refuse a missing profile before any work
        if any(item == o[0] for o in out):
            raise ProfileError(f"--controllers: {item!r} given twice; give each controller once")
        out.append((item, kind, ref))
    if not out:
        raise ProfileError("--controllers: give at least one controller, e.g. abc,pid,ardusub")
    return out


def parse_experiments(text: str) -> list:
    names = [x.strip().lower() for x in text.split(",") if x.strip()]
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise ProfileError(f"--experiments {text!r}: use a list of {', '.join(EXPERIMENTS)}, e.g. e1,e2")
    if len(set(names)) != len(names):
        raise ProfileError(f"--experiments {text!r}: each experiment once")
    return [EXPERIMENTS[n] for n in names]


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def prepare_dir(out: Path, spec: SweepSpec, resume: bool) -> list[dict]:
    """Check the output directory; return the finished chunks (resume) or []."""
    man = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise ProfileError(f"--out {out}: exists and is not a directory; give a directory")
    if resume:
        if not man.exists():
            raise ProfileError(f"--resume: {out} holds no sweep (no sweep.json); drop --resume to start one")
        old = json.loads(man.read_text())
        if old != spec.manifest():
            diff = sorted(k for k in set(old) | set(spec.manifest()) if old.get(k) != spec.manifest().get(k))
            raise ProfileError(f"--resume: the sweep in {out} was started with other inputs ({', '.join(diff)}); "
                               "give the same arguments or another --out")
    elif out.exists() and any(out.iterdir()):
        raise ProfileError(f"--out {out}: directory is not empty; give a new directory (or --resume to continue a sweep)")
    (out / ".chunks").mkdir(parents=True, exist_ok=True)
    probe = out / f".probe{os.getpid()}"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ProfileError(f"--out {out}: cannot write ({exc.strerror})") from None
    if not resume:
        _write_text_atomic(man, json.dumps(spec.manifest(), indent=1) + "\n")
    done = []
    n_chunks = len(spec.chunks())
    for f in sorted((out / ".chunks").glob("chunk_*.json")):
        try:
            r = json.loads(f.read_text())
        except (OSError, ValueError):
            continue  # a torn file cannot exist (rename), but be safe: rerun that chunk
        if 0 <= r.get("chunk", -1) < n_chunks:
            done.append(r)
    return done


def write_outputs(out: Path, spec: SweepSpec, results: list[dict], report: bool = True) -> dict:
    summ = summarize(spec, results)
    if not summ["complete"]:
        summ["note"] = (f"interrupted: {summ['n']} of {spec.n} plants finished; continue with --resume")
    _write_text_atomic(out / "runs.csv", runs_csv(spec, results))
    _write_text_atomic(out / "summary.json", json.dumps(summ, indent=1, allow_nan=False) + "\n")
    if report and results:
        from .report import write_report

        write_report(out, spec, results, summ)
    return summ


def run_sweep(spec: SweepSpec, out: Path, workers: int = 1, dask: str | None = None, resume: bool = False,
              progress: bool = True, report: bool = True) -> tuple[dict, bool]:
    """Run (or continue) the sweep into `out`; return (summary, interrupted)."""
    out = Path(out)
    done = prepare_dir(out, spec, resume)
    have = {r["chunk"] for r in done}
    todo = [c for c in range(len(spec.chunks())) if c not in have]
    prebuild(spec)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=spec.n, initial=sum(len(r["plants"]) for r in done), unit="plant", file=sys.stderr,
                   desc="sweep", dynamic_ncols=True)

    def on_done(r):
        write_json_atomic(out / ".chunks" / f"chunk_{r['chunk']:05d}.json", r)
        done.append(r)
        if bar is not None:
            bar.update(len(r["plants"]))

    interrupted = False
    try:
        execute(spec, todo, on_done, workers=workers, dask=dask)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    summ = write_outputs(out, spec, done, report=report)
    return summ, interrupted


def write_plant(spec: SweepSpec, i: int, path: Path) -> None:
    """Plant i of the sweep as a plant file (rerun it alone with abcdepth sim --plant PATH)."""
    from .dist import plant_toml

    data, att = spec.dist.plant_dict(spec.seed, i)
    text = plant_toml(data, f"plant {i} of sweep {spec.dist.src} (sha256 {spec.dist.sha256[:12]}), seed {spec.seed}"
                      + (f", redrawn {att} times" if att else ""))
    path = Path(path)
    _write_text_atomic(path, text)
