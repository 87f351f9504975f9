"""Sweep runner: chunks of plants, each chunk one batched simulation per experiment, on any executor.

A chunk is a fixed range of plant indices (the chunk size is an input of the sweep, not of
the executor), so every executor and worker count computes the same lanes in the same
batches and the summary is the same byte for byte.  Finished chunks are kept in
DIR/.chunks/ (one JSON each, written to a temporary name and renamed): an interrupted
sweep keeps them, and ``--resume`` runs only the missing ones.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import numpy as np

from codegen.profile import ProfileError, load_profile_ref

from .dist import Distribution
from .engine import Experiment, draws_needed, run_lanes
from .plantbatch import noise_stream
from .runmetrics import feasibility, feasibility_under, run_rows


@dataclass
class SweepSpec:
    """Everything that determines a sweep's numbers (and nothing about how it is executed)."""

    dist: Distribution
    seed: int
    n: int
    controllers: list[tuple[str, str, str]]   # (key as written, kind, profile reference)
    experiments: list[Experiment]
    profile: str = "paper"                    # --profile: feasibility band, bare controller names
    chunk: int = 100
    preview: bool = False                     # --preview: every experiment's schedule known ahead

    def chunks(self) -> list[range]:
        return [range(a, min(a + self.chunk, self.n)) for a in range(0, self.n, self.chunk)]

    def manifest(self) -> dict:
        """What --resume compares: the inputs by content, so an edited profile or base plant is noticed."""
        refs = sorted({self.profile} | {c[2] for c in self.controllers})
        return {"plants": self.dist.src, "plants_sha256": self.dist.sha256, "seed": self.seed, "n": self.n,
                "profiles_sha256": {r: get_profile(r).sha256 for r in refs},
                "base_plant_sha256": self.dist.base.raw and _sha(self.dist.base.raw),
                "controllers": [c[0] for c in self.controllers], "profile": self.profile, "chunk": self.chunk,
                **({"preview": True} if self.preview else {}),
                "experiments": [{"name": e.name, "z0s": list(e.z0s), "schedule": [list(x) for x in e.schedule],
                                 "duration": e.duration, "warmup": e.warmup,
                                 **({} if e.scenario is None else {"scenario": vars(e.scenario)})}
                                for e in self.experiments]}


def _sha(data: dict) -> str:
    import hashlib
    import json

    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


_CTL_CACHE: dict = {}
_PROFILE_CACHE: dict = {}


def get_profile(ref: str):
    if ref not in _PROFILE_CACHE:
        _PROFILE_CACHE[ref] = load_profile_ref(ref)
    return _PROFILE_CACHE[ref]


def get_controller(kind: str, ref: str, env=None):
    """The controller object (built once per process: the C is compiled once and then loaded); with a
    preview envelope `env`, built for host.preview.preview_profile (the nominal inverse switched on)."""
    from host.controllers import make_controller

    key = (kind, ref, env)
    if key not in _CTL_CACHE:
        prof = get_profile(ref)
        if env is not None:
            from host.preview import preview_profile

            prof = preview_profile(prof, env)
        _CTL_CACHE[key] = make_controller(kind, prof)
    return _CTL_CACHE[key]


def _feed(ex, ctls, meta, dist, n: int):
    """(z_d, commands) of a planned experiment: each lane's plan from its controller's profile and the
    distribution's base plant as the nominal model (the controller does not know the drawn plant)."""
    from host import preview as pv

    cache, rows = {}, []
    for ci, _, z0 in meta:
        key = (ci, z0)
        if key not in cache:
            prof = ctls[ci][2]
            pre = pv.make_preview(pv.from_pairs(ex.schedule), prof, dist.base, z0, ex.duration, known=ex.preview,
                                  env=pv.envelope(prof, dist.base))
            cache[key] = pre
        rows.append(cache[key].command[:n])
    return cache[(meta[0][0], meta[0][2])].z_d[:n], np.array(rows)


def plant_columns(dist: Distribution, data: dict) -> dict:
    out = {}
    for lf in dist.leaves:
        if lf.kind == "fixed":
            continue
        v = data[lf.section][lf.key]
        out[lf.column] = v if lf.index is None else v[lf.index]
    return out


def run_chunk(spec: SweepSpec, cid: int) -> dict:
    """Simulate chunk `cid` (every controller and experiment on its plants); JSON-ready result."""
    from host.plant import plant_from_dict

    idx = list(spec.chunks()[cid])
    base_prof = get_profile(spec.profile)
    band = (base_prof.u_cl, base_prof.u_cr)
    datas = [spec.dist.plant_dict(spec.seed, i) for i in idx]
    plants = [plant_from_dict(d, src=d["name"]) for d, _ in datas]
    plants_out = []
    for i, (d, att), p in zip(idx, datas, plants):
        cls, margin = feasibility(p, band)
        plants_out.append({"plant": i, "name": d["name"], "env_seed": p.seed, "redraws": att, "feasibility": cls,
                           "margin": None if math.isinf(margin) else margin, "params": plant_columns(spec.dist, d)})
        for ex in spec.experiments:  # a plant that changes under way (E4) is feasible if it stays holdable
            if ex.scenario is not None:
                plants_out[-1][f"feasibility_{ex.name}"] = feasibility_under(p, band, ex.scenario)[0]
    if spec.preview:
        from host.preview import envelope

        ctls = [(key, get_controller(kind, ref, envelope(get_profile(ref), spec.dist.base)), get_profile(ref))
                for key, kind, ref in spec.controllers]
    else:
        ctls = [(key, get_controller(kind, ref), get_profile(ref)) for key, kind, ref in spec.controllers]
    rows, records = [], []
    by_dt: dict[float, list[int]] = {}
    for ci, (_, _, prof) in enumerate(ctls):
        by_dt.setdefault(prof.dt, []).append(ci)
    nd = max(draws_needed(plants, dt, spec.experiments) for dt in by_dt)
    noise = np.array([noise_stream(p, nd) for p in plants]).reshape(len(plants), nd)
    res: dict = {}
    for ex in spec.experiments:
        for dt, cis in by_dt.items():
            lanes, lane_noise, z0s, groups, meta = [], [], [], [], []
            for ci in cis:
                start = len(lanes)
                for pi, p in enumerate(plants):
                    for z0 in ex.z0s:
                        lanes.append(p)
                        lane_noise.append(pi)
                        z0s.append(z0)
                        meta.append((ci, pi, z0))
                groups.append((ctls[ci][1], slice(start, len(lanes))))
            feed = _feed(ex, ctls, meta, spec.dist, int(round(ex.duration / dt))) if ex.planned else None
            rec = run_lanes(dt, lanes, noise, lane_noise, z0s, groups, ex, feed)
            for lane, (ci, pi, z0) in enumerate(meta):
                prof = ctls[ci][2]
                band_pwm = (rec.neutral[lane] + prof.u_cl, rec.neutral[lane] + prof.u_cr)
                res[(ci, pi, ex.name, z0)] = run_rows(ex.name, rec.run(lane), z0, ex.duration, band_pwm)
    for pi, i in enumerate(idx):
        for ci, (key, _, _) in enumerate(ctls):
            for ex in spec.experiments:
                summ = []
                for z0 in ex.z0s:
                    rr = res[(ci, pi, ex.name, z0)]
                    for window, m in rr:
                        rows.append({"plant": i, "controller": key, "experiment": ex.name, "z0_m": z0, "window": window,
                                     **m})
                    summ.append(rr[-1][1])
                records.append({"plant": i, "controller": key, "experiment": ex.name,
                                "pass": all(s["pass"] for s in summ),
                                "rmse_m": float(math.sqrt(sum(s["rmse_m"] ** 2 for s in summ) / len(summ))),
                                "tail_max_abs_error_m": max(s["tail_max_abs_error_m"] for s in summ),
                                "lost": any(s["lost"] for s in summ), "oscillating": any(s["oscillating"] for s in summ),
                                "pwm_violations": sum(s["pwm_violations"] for s in summ)})
    return {"chunk": cid, "plants": plants_out, "rows": rows, "records": records}


# ------------------------------------------------------------------ executors


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent (which stops them and writes what finished)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _local(spec, todo, workers, on_done, retries=2):
    """Local processes (spawned). A chunk whose pool broke is run again on its own (one worker),
    so a chunk that kills its worker is the one blamed; it gets `retries` more tries."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    from codegen.errors import AbcDepthError

    def one_pass(chunks, n_workers):
        ex = ProcessPoolExecutor(max_workers=n_workers, mp_context=mp.get_context("spawn"),
                                 initializer=_ignore_sigint)
        futs = {ex.submit(run_chunk, spec, c): c for c in chunks}
        broken = []
        try:
            for f in as_completed(futs):
                try:
                    on_done(f.result())
                except BrokenProcessPool:
                    broken.append(futs[f])
        except KeyboardInterrupt:
            ex.shutdown(wait=False, cancel_futures=True)
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
            raise
        ex.shutdown(wait=True, cancel_futures=True)
        return broken

    suspects = one_pass(list(todo), min(workers, len(todo)))
    tries = {c: 0 for c in suspects}
    while suspects:
        c = suspects.pop(0)
        if one_pass([c], 1):
            tries[c] += 1
            if tries[c] > retries:
                raise AbcDepthError(f"sweep: chunk {c} killed its worker {tries[c]} times; giving up "
                                    "(what finished is kept: rerun with --resume)")
            suspects.append(c)


DASK_CONNECT_S = 5   # how long a scheduler address may take to answer


def check_scheduler(address: str) -> None:
    """A scheduler answers at `address` (before any output is made), or one line."""
    from dask.distributed import Client

    try:
        Client(address, timeout=DASK_CONNECT_S).close()
    except (OSError, TimeoutError) as exc:
        raise ProfileError(f"--dask {address}: no scheduler answered within {DASK_CONNECT_S} s "
                           f"({type(exc).__name__}); start one (dask scheduler) or give 'local'") from None


def _dask(spec, todo, address, workers, on_done, retries=2):
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if address == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    elif address == "local-threads":  # in-process cluster (tests)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=False, dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout=DASK_CONNECT_S)
        except (OSError, TimeoutError) as exc:
            raise ProfileError(f"--dask {address}: no scheduler answered within {DASK_CONNECT_S} s "
                               f"({type(exc).__name__}); start one (dask scheduler) or give 'local'") from None
    try:
        futs = [client.submit(run_chunk, spec, c, retries=retries, pure=False, key=f"sweep-chunk-{c}-{os.getpid()}")
                for c in todo]
        try:
            for f in as_completed(futs):
                on_done(f.result())
        except BaseException:
            client.cancel(futs)
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def execute(spec: SweepSpec, todo: list[int], on_done, workers: int = 1, dask: str | None = None) -> None:
    """Run chunks `todo`, calling on_done(result) as each finishes (in completion order)."""
    if dask:
        _dask(spec, todo, dask, workers, on_done)
    elif workers <= 1 or len(todo) <= 1:
        for c in todo:
            on_done(run_chunk(spec, c))
    else:
        _local(spec, todo, workers, on_done)


def prebuild(spec: SweepSpec) -> None:
    """Build every controller (compiles the C once) and the batched plant before workers start."""
    from .plantbatch import _lib

    _lib()
    for _, kind, ref in spec.controllers:
        get_controller(kind, ref)


def write_json_atomic(path, obj) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, allow_nan=False, separators=(",", ":")))
    os.replace(tmp, path)
