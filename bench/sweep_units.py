"""Sweep the ABC's length unit (and estimator bandwidth) on E1-E3, default plant, with the warm-up.

Prints one line per setting: tracking (RMSE, IA) next to the command's chattering
(thrust reversals per second, RMS of the step-to-step change of u).  The numbers quoted
in docs/model.md come from this script.
Run: python bench/sweep_units.py [units,comma,separated] [bandwidths]
"""
import itertools
import sys

from codegen.profile import load_profile
from host.plant import load_plant
from host.sim import simulate
from host.experiments import E2_SCHEDULE as E2, WARMUP_S
from host.metrics import window_metrics, last_max_abs_error


def evaluate(p, pl, kind="abc"):
    r1 = simulate(p, pl, kind, 0.5, [(0, 0.65)], 85, warmup=WARMUP_S)
    m1 = window_metrics(r1, 0, 85, 0.5)
    r2 = simulate(p, pl, kind, 0.5, E2, 267, warmup=WARMUP_S)
    w = [window_metrics(r2, a, b, f) for (a, b, f) in [(10, 93, 0.5), (112, 185, 0.65), (191, 267, 0.85)]]
    e3 = [last_max_abs_error(simulate(p, pl, kind, 0.65 + e0, [(0, 0.65)], 85, warmup=WARMUP_S)) for e0 in (0.30, 0.13, -0.31, -0.16)]
    return m1, w, e3


if __name__ == "__main__":
    base = load_profile()
    pl = load_plant()
    units = [float(x) for x in sys.argv[1].split(",")] if len(sys.argv) > 1 else [1.0, 0.01, 0.001, 1e-4, 5e-5, 1e-5]
    bws = [float(x) for x in sys.argv[2].split(",")] if len(sys.argv) > 2 else [base.estimator_bandwidth_hz]
    for unit, bw in itertools.product(units, bws):
        p = base.with_changes(units={"length_unit_m": unit}, estimator={"bandwidth_hz": bw})
        m1, w, e3 = evaluate(p, pl)
        print(f"unit={unit:g} bw={bw:g}  E1 rmse={m1['rmse_m']*100:.2f}cm ia={m1['ia_m']:.2f} "
              f"chg/s={m1['sign_changes_per_s']:.2f} du={m1['du_rms_us']:.1f} | E2 rmse(cm)="
              + " ".join(f"{x['rmse_m']*100:.2f}" for x in w)
              + " | E3 last20 max(cm)=" + " ".join(f"{x*100:.1f}" for x in e3), flush=True)
