"""Print the fixed-point format table of a profile's law (codegen/law: range, Q format, per-step round-off
bound of every state and stored signal) and the measured quantisation error of u, fixed twin vs float64.

Both controllers get the same measured-depth sequence (recorded from a closed loop of the float
reference on the default plant, E2 with its warm-up, plus E3's four runs), so the difference is the
arithmetic alone.  Output: markdown for docs/fixed-point.md.
Run: python bench/fixed_report.py [profile]
"""
import sys

import numpy as np

from codegen.law.design import FloatController, fixed_design
from codegen.profile import load_profile
from codegen.variants import variant_for
from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E3_ERRORS, WARMUP_S
from host.plant import load_plant
from host.sim import simulate


def format_table(F) -> str:
    g = F.g
    rows = ["| field | kind | range | Q format | round-off bound per step |", "|---|---|---|---|---|"]
    for d in g.states + g.signals:
        nid = d.node.id
        lo, hi = F.ranges.get(nid, (float("nan"), float("nan")))
        f = F.frac.get(nid)
        src = d.next.id if d.kind == "state" else nid
        rows.append(f"| {d.name} | {d.kind} | [{lo:.6g}, {hi:.6g}] {d.unit} | "
                    f"{'-' if f is None else f'Q{f}'} | {F.err.get(src, 0.0):.3g} |")
    return "\n".join(rows)


def compare(p, z_meas, z_d):
    fl, fi = FloatController(p), variant_for(p).twin(p)
    F = fixed_design(p)
    sf, si = fl.init(), fi.init()
    fu = 2.0 ** -F.fmt("u")
    du = []
    for zm, zd in zip(z_meas, z_d):
        sf, of = fl.step(sf, float(zm), float(zd))
        si = fi.step(si, int(round(zm * 1e6)), int(round(zd * 1e6)))
        du.append(si.u * fu - of.u)
    return np.abs(np.array(du))


def main() -> None:
    p = load_profile(sys.argv[1] if len(sys.argv) > 1 else "paper")
    F = fixed_design(p)
    print(format_table(F))
    plant = load_plant()
    runs = [simulate(p, plant, "law", 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S)]
    runs += [simulate(p, plant, "law", 0.65 + e0, E1_SCHEDULE, 85.0, warmup=WARMUP_S)
             for e0 in E3_ERRORS]
    d = np.concatenate([compare(p, r.z_meas, r.z_d) for r in runs])
    print(f"\n|u fixed - u float64| on {len(d)} samples: mean {d.mean():.4f} µs, p99 {np.percentile(d, 99):.4f} µs, "
          f"max {d.max():.4f} µs")


if __name__ == "__main__":
    main()
