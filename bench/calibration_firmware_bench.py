"""Calibration through the whole firmware (issue 16): the host build of the firmware (`abcdepth
vehicle`, a real pty) plays its procedure (firmware_stm32/app/calib.c), `abcdepth calibrate --port`'s
code (host/calibrate/live.py) drives and records it over MAVLink, and the record is fitted.

    .venv/bin/python bench/calibration_firmware_bench.py [--plants a,b] [--runs 3] [--speed 100]

Each run's start falls at a moment set by the wall clock (the pty, the scheduler), so runs of one
plant differ: --runs repeats each plant.  Prints one line per run and the spread per parameter.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.profile import load_profile  # noqa: E402
from host.calibrate.api import calibrate_record, errors  # noqa: E402
from host.calibrate.live import run_live  # noqa: E402
from host.plant import PLANT_DIR, load_plant  # noqa: E402
from host.vehicle import PtyPort, run_vehicle  # noqa: E402

COLS = ("u_l", "u_r", "g_l", "g_r", "B", "d_l", "d_q", "tau")
TARGET = {"u_l": 2.0, "u_r": 2.0, "g_l": 10.0, "g_r": 10.0, "B": 0.1, "d_l": 25.0, "d_q": 25.0, "tau": None}


def one_run(prof, plant, speed: float) -> dict:
    port = PtyPort()
    th = threading.Thread(target=run_vehicle, args=(prof, plant, port, 1.75, [(0.0, 1.75)], 240.0),
                          kwargs=dict(speed=speed, status=None), daemon=True)
    th.start()
    time.sleep(0.3)
    t0 = time.monotonic()
    try:
        live = run_live(prof, port.name, speed=speed, progress=None)
        wall = time.monotonic() - t0
        if not live.complete:
            return {"plant": plant.name, "result": live.reason, "wall_s": wall}
        res = calibrate_record(live.record, prof, plant, "bench")
        return {"plant": plant.name, "result": live.reason, "duration_s": live.record.duration_s, "wall_s": wall,
                "lost": live.lost, "recoveries": live.recoveries, **errors(res.fit, plant)}
    finally:
        import os
        import select

        os.set_blocking(port.slave, False)
        while th.is_alive():      # drain the pty until the vehicle ends, or its writes block it
            if select.select([port.slave], [], [], 0.05)[0]:
                try:
                    os.read(port.slave, 65536)
                except OSError:
                    pass
        th.join()        # one firmware instance at a time (the host port is a singleton)
        port.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", default=",".join(sorted(p.stem for p in PLANT_DIR.glob("*.toml"))))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speed", type=float, default=100.0)
    ap.add_argument("--profile", default="paper")
    a = ap.parse_args(argv)
    prof = load_profile(a.profile)
    rows = []
    for name in a.plants.split(","):
        plant = load_plant(name)
        for _ in range(a.runs):
            r = one_run(prof, plant, a.speed)
            rows.append(r)
            print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()), flush=True)
    print()
    print("| plant | runs | " + " | ".join(COLS) + " | run s | wall s |")
    print("|---|---|" + "---|" * (len(COLS) + 2))
    for name in a.plants.split(","):
        rs = [r for r in rows if r["plant"] == name and "u_l" in r]
        if not rs:
            continue
        cells = []
        for c in COLS:
            lo, hi = min(r[c] for r in rs), max(r[c] for r in rs)
            n_in = sum(abs(r[c]) <= TARGET[c] for r in rs) if TARGET[c] else None
            cells.append(f"{lo:+.2f} .. {hi:+.2f}" + (f" ({n_in}/{len(rs)})" if n_in is not None else ""))
        print(f"| {name} | {len(rs)} | " + " | ".join(cells) + f" | {statistics.median(r['duration_s'] for r in rs):.0f} "
              f"| {statistics.median(r['wall_s'] for r in rs):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
