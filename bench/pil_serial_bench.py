"""PIL over a pty (docs/pil.md "PIL over the serial port"): for each profile, the board's PIL image on the
virtual board (`abcdepth board --pty --speed 0`) and `abcdepth pil --port` against it; prints steps, the
LSB difference, DWT cycles per step (min/median/max), wall time and steps per wall second. Asserts
nothing. Run: PYTHONPATH=. python bench/pil_serial_bench.py [--steps N] [profile ...]
"""
import argparse
import json
import select
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "host.cli"]


def one(profile: str, steps: int) -> dict:
    from codegen.profile import load_profile
    from host.pil.serial_build import build_serial_image

    elf = build_serial_image(load_profile(profile)).elf
    b = subprocess.Popen(CLI + ["board", "--elf", str(elf), "--pty", "--speed", "0"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        select.select([b.stdout], [], [], 120)
        pty = b.stdout.readline().strip()
        t0 = time.perf_counter()
        p = subprocess.run(CLI + ["pil", "--port", pty, "--profile", profile, "--steps", str(steps), "--json"],
                           cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    finally:
        b.terminate()
        b.communicate(timeout=60)
    if p.returncode != 0:
        return {"profile": profile, "error": p.stderr.strip().splitlines()[-1:]}
    d = json.loads(p.stdout)
    return {"profile": profile, "steps": d["steps"], "lsb": d["max_lsb_diff"], "cycles": d["cycles_per_step"],
            "wall_s": wall, "steps_per_s": d["steps"] / wall, "resent": d["link"]["resent"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("profiles", nargs="*", default=["paper", "robust", "pid", "adrc"])
    a = ap.parse_args()
    print("| profile | steps | max LSB | cycles min / median / max | wall s | steps/s | resent |")
    print("|---|---|---|---|---|---|---|")
    for prof in a.profiles:
        r = one(prof, a.steps)
        if "error" in r:
            print(f"| {prof} | error: {r['error']} |||||")
            continue
        c = r["cycles"]
        print(f"| {prof} | {r['steps']} | {r['lsb']} | {c['min']} / {c['median']} / {c['max']} | {r['wall_s']:.1f} | "
              f"{r['steps_per_s']:.0f} | {r['resent']} |", flush=True)


if __name__ == "__main__":
    main()
