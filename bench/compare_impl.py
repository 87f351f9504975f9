"""Side-by-side table of two experiment outputs (e.g. float64 reference vs generated C).

Run: python bench/compare_impl.py out/experiments out/experiments_c
"""
import json
import sys
from pathlib import Path


def rows(a: dict, b: dict):
    for label in a["E1"]:
        yield "E1", label, "all", a["E1"][label]["all"], b["E1"][label]["all"]
    for label in ("ABC",):
        for w in ("T1", "T2", "T3"):
            yield "E2", label, w, a["E2"][label][w], b["E2"][label][w]
    for label in a["E3"]:
        yield "E3", label, "all", a["E3"][label]["ABC_wic"]["all"], b["E3"][label]["ABC_wic"]["all"]


def main(da: str, db: str) -> None:
    a = json.loads((Path(da) / "metrics.json").read_text())
    b = json.loads((Path(db) / "metrics.json").read_text())
    print("| exp | run | window | RMSE cm float64 | RMSE cm fixed C | IA m float64 | IA m fixed C | Δu RMS µs float64 | Δu RMS µs fixed C | PWM range fixed C |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for exp, label, w, x, y in rows(a, b):
        print(f"| {exp} | {label} | {w} | {x['rmse_m'] * 100:.2f} | {y['rmse_m'] * 100:.2f} | {x['ia_m']:.2f} | {y['ia_m']:.2f} "
              f"| {x['du_rms_us']:.2f} | {y['du_rms_us']:.2f} | {y['pwm_min_us']:.0f}–{y['pwm_max_us']:.0f} |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
