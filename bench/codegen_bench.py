"""Code-generation benchmarks: host speed of each implementation and Cortex-M4 size of the generated controller.

Prints; asserts nothing.  Run: python bench/codegen_bench.py  (or make bench)
"""
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from codegen.generate import generate
from codegen.profile import load_profile
from codegen.reference import make_controller
from codegen.variants import variant_for
from host.controllers import make_controller as make_host_controller
from host.cbuild import CController
from host.experiments import E2_SCHEDULE, WARMUP_S
from host.plant import load_plant
from host.sim import simulate


def rate(fn, n):
    t0 = time.perf_counter()
    fn(n)
    return n / (time.perf_counter() - t0)


def main() -> None:
    p = load_profile()
    rng = np.random.default_rng(0)
    z_m = 0.5 + np.cumsum(rng.normal(0, 0.002, 200_000))
    z_um = [int(round(x * 1e6)) for x in z_m]
    zd_um = [650_000] * len(z_um)

    def py_float(n):
        c = make_controller("abc", p)
        st = c.init()
        for k in range(n):
            st, _ = c.step(st, float(z_m[k]), 0.65)

    def py_fixed(n):
        c = variant_for(p).twin(p)
        st = c.init()
        for k in range(n):
            st = c.step(st, z_um[k], 650_000)

    cc = CController(p)

    def c_single(n):
        st = cc.init()
        step = cc.lib.abc_step
        for k in range(n):
            step(st, z_um[k], 650_000)

    def c_batch(n):
        st = cc.init()
        cc.batch(st, z_um[:n], zd_um[:n])

    p32 = p.with_changes(numeric="f32")
    tw32, cc32 = variant_for(p32).twin(p32), CController(p32)

    def py_f32(n):
        st = tw32.init()
        for k in range(n):
            st = tw32.step(st, z_um[k], 650_000)

    def c32_batch(n):
        st = cc32.init()
        cc32.batch(st, z_um[:n], zd_um[:n])

    print("| implementation | steps/s |\n|---|---|")
    for name, fn, n in (("Python float64 reference", py_float, 20_000), ("Python fixed-point twin", py_fixed, 5_000),
                        ("Python float32 twin", py_f32, 2_000), ("C float32, batch step", c32_batch, 200_000),
                        ("C, one cffi call per step", c_single, 200_000), ("C, batch step", c_batch, 200_000)):
        print(f"| {name} | {rate(fn, n):,.0f} |", flush=True)
    pl = load_plant()
    for label, ctl in (("Python float64", "abc"), ("C (host)", make_host_controller("c", p))):
        t0 = time.perf_counter()
        simulate(p, pl, ctl, 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)
        print(f"E2 closed loop (267 s + {WARMUP_S:.0f} s warm-up), ABC in {label}: {time.perf_counter() - t0:.2f} s wall")
    arm = shutil.which("arm-none-eabi-gcc")
    if not arm:
        print("Cortex-M4 size: skipped (arm-none-eabi-gcc not installed)")
        return
    for numeric in ("fixed", "f32"):
        with tempfile.TemporaryDirectory() as td:
            generate(p.with_changes(numeric=numeric), Path(td))
            obj = Path(td) / "c.o"
            subprocess.run([arm, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Os", "-std=c99",
                            "-ffp-contract=off", "-ffunction-sections", "-fdata-sections", "-c",
                            str(Path(td) / "abc_controller.c"), "-o", str(obj)], check=True)
            out = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True, check=True).stdout
            print(f"Cortex-M4 (-Os, numeric = {numeric}) size of the generated controller:")
            print(out.strip())


if __name__ == "__main__":
    main()
