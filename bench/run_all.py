"""Benchmarks: print figures, assert nothing.  Run: make bench

- controller steps per second of each Python reference controller;
- wall time of one E2 closed loop (267 s simulated, plus the 120 s warm-up) per controller.
"""
import sys
import time
from pathlib import Path

from codegen.profile import load_profile
from codegen.reference import make_controller
from host.experiments import E2_SCHEDULE, WARMUP_S
from host.plant import load_plant
from host.sim import simulate


def steps_per_second(kind: str, n: int = 20000) -> float:
    p = load_profile()
    c = make_controller(kind, p)
    st = c.init()
    t0 = time.perf_counter()
    for k in range(n):
        st, _ = c.step(st, 0.5 + 0.001 * (k % 7), 0.6)
    return n / (time.perf_counter() - t0)


def main() -> None:
    p, pl = load_profile(), load_plant()
    print("| controller | Python steps/s | E2 closed loop wall time s |")
    print("|---|---|---|")
    for kind in ("abc", "abc-woc", "pid", "ardusub"):
        sps = steps_per_second(kind)
        t0 = time.perf_counter()
        simulate(p, pl, kind, 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)
        print(f"| {kind} | {sps:,.0f} | {time.perf_counter() - t0:.2f} |", flush=True)


if __name__ == "__main__":
    main()
    print()
    import codegen_bench  # noqa: E402  (bench/ is the script's directory)

    codegen_bench.main()
    print()
    import subprocess

    # robustness sweep: batched 1,000 plants vs the sequential loop on 20
    subprocess.run([sys.executable, str(Path(__file__).with_name("sweep_bench.py"))], check=False)
    print()

    # flash and static RAM per module, the stack's call-graph bound (needs arm-none-eabi-gcc)
    subprocess.run([sys.executable, str(Path(__file__).with_name("memory_bench.py"))], check=False)
    print()
    # the robustness sweep at 20 Hz and at 50 Hz (paper ABC, robust ABC, PID)
    subprocess.run([sys.executable, str(Path(__file__).with_name("sweep50.py"))], check=False)
    print()
    # instructions per step on the emulated Cortex-M4, sizes (needs arm-none-eabi-gcc and unicorn)
    subprocess.run([sys.executable, str(Path(__file__).with_name("pil_bench.py"))], check=False)
    print()
    # the law modules: saturating ops and instructions before/after, the round-off bound on 100,000 states
    subprocess.run([sys.executable, str(Path(__file__).with_name("law_bench.py"))], check=False)
    print()
    # the flashed image on the virtual STM32F429: E1 wall time, instructions per control period
    subprocess.run([sys.executable, str(Path(__file__).with_name("vboard_bench.py"))], check=False)
