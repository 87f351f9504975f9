"""Print the fixed-point format table and the measured quantisation error of u (fixed twin vs float64).

Both controllers get the same measured-depth sequence (recorded from a closed loop of the
float reference on the default plant, E2 with its warm-up, plus E3's four runs), so the
difference is the arithmetic alone.  Output: markdown for docs/fixed-point.md.
Run: python bench/fixed_report.py [profile]
"""
import sys

import numpy as np

from codegen.fixed_design import design, format_table
from codegen.fixed_reference import FixedABC
from codegen.profile import load_profile
from codegen.reference import ABC
from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E3_ERRORS, WARMUP_S
from host.plant import load_plant
from host.sim import simulate


def compare(p, z_meas, z_d):
    fl, fi = ABC(p), FixedABC(p)
    sf, si = fl.init(), fi.init()
    fu = 2.0 ** -fi.d.f("u")
    du, flips = [], 0
    for zm, zd in zip(z_meas, z_d):
        sf, of = fl.step(sf, float(zm), float(zd))
        si = fi.step(si, int(round(zm * 1e6)), int(round(zd * 1e6)))
        du.append(si.u * fu - of.u)
        flips += (of.s > p.epsilon) != (si.s * 2.0 ** -fi.d.f("s") > p.epsilon)
    return np.array(du), flips


def main(name="paper"):
    p = load_profile(name)
    d = design(p)
    print("| signal | range | unit | format | LSB | meaning |\n|---|---|---|---|---|---|")
    for r in format_table(d):
        print(f"| {r['signal']} | [{r['lo']:.4g}, {r['hi']:.4g}] | {r['unit']} | {r['q']} | {r['lsb']:.3g} | {r['meaning']} |")
    pl = load_plant()
    runs = [simulate(p, pl, "abc", 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)]
    runs += [simulate(p, pl, "abc", 0.65 + e0, E1_SCHEDULE, 85.0, warmup=WARMUP_S) for e0 in E3_ERRORS]
    res = [compare(p, r.z_meas, r.z_d) for r in runs]
    du = np.concatenate([x[0] for x in res])
    flips = sum(x[1] for x in res)
    a = np.abs(du)
    print(f"\nsamples {len(a)} (same inputs to both, from E2 and E3 closed loops; the float reference starts cold,"
          f" the warm-up is not replayed)")
    print(f"|u_fixed - u_float| µs: median {np.median(a):.3g}, p99 {np.percentile(a, 99):.3g}, "
          f"p99.9 {np.percentile(a, 99.9):.3g}, max {a.max():.3g}")
    print(f"samples where the two disagree on the side of the boundary layer (s > epsilon): {flips}")
    print(f"exp table: {d.ints['EXP_N']} points, max abs error "
          f"{__import__('codegen.fixedpoint', fromlist=['x']).exp_neg_max_error(d.f('mu'), d.ints['EXP_K'], d.ints['EXP_N']):.3g}")


if __name__ == "__main__":
    main(*sys.argv[1:])
