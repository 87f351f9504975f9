"""Does the faster loop help across plants?  The robustness sweep at 20 Hz and at 50 Hz (the MS5837's
limit at OSR 2048) for the paper ABC, the extended ABC and the PID, each as generated C.

The 50 Hz profiles are the bundled ones with what paper50.toml changes against paper.toml (loop
rate, OSR, sample timeout in periods); the 50 Hz plants are the sweep distribution's with the sensor
sampling at 50 Hz.  Prints one table (asserts nothing); docs/results.md holds a copy.

    python bench/sweep50.py [--n 300] [--seed 2]
"""
from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.profile import load_profile  # noqa: E402
from codegen.resources import codegen_dir, host_dir  # noqa: E402

CHANGES = {"rate_hz": "50.0", "osr": "2048", "sample_timeout_periods": "5"}


def fifty(name: str, out: Path) -> Path:
    """The bundled profile `name` at 50 Hz, as paper50.toml is paper.toml at 50 Hz."""
    text = (codegen_dir() / "profiles" / f"{name}.toml").read_text()
    for key, value in CHANGES.items():
        text, n = re.subn(rf"^({key}\s*=\s*)[^#\n]*", rf"\g<1>{value}    ", text, count=1, flags=re.M)
        assert n == 1, f"{name}.toml: {key} not found"
    text = re.sub(r'^(name\s*=\s*)"([^"]+)"', r'\1"\g<2>50"', text, count=1, flags=re.M)
    path = out / f"{name}50.toml"
    path.write_text(text)
    load_profile(path)     # valid, or one line saying why
    return path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args()
    from host.sweep.api import parse_controllers, parse_experiments, run_sweep
    from host.sweep.dist import load_distribution
    from host.sweep.runner import SweepSpec

    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        dist_text = (host_dir() / "plants" / "sweeps" / "default.toml").read_text()
        dist_text = dist_text.replace('name = "default"', 'name = "default50"')
        dist_text = dist_text.replace("[sensor]\n", "[sensor]\nrate_hz = 50.0\n", 1)
        (d / "default50.toml").write_text(dist_text)
        sets = {20: ("default", {"ABC paper": "c@paper", "ABC robust": "c@robust", "PID": "c@pid"}),
                50: (str(d / "default50.toml"), {"ABC paper": "c@paper50",
                                                 "ABC robust": f"c@{fifty('robust', d)}",
                                                 "PID": f"c@{fifty('pid', d)}"})}
        rows = []
        for hz, (plants, ctls) in sets.items():
            prof = "paper" if hz == 20 else "paper50"
            spec = SweepSpec(load_distribution(plants), a.seed, a.n,
                             parse_controllers(",".join(ctls.values()), prof), parse_experiments("e1,e2"),
                             profile=prof)
            summ, _ = run_sweep(spec, d / f"sweep{hz}", workers=a.workers or 1, report=False, progress=False)
            for label, key in ctls.items():
                s = summ["controllers"][key]
                rows.append((label, hz, s["e1"], s["e2"]))
    print(f"sweep: {a.n} plants, seed {a.seed}, generated C; pass = last-20 s error within 4 cm (E1) / "
          "the sweep's E2 criterion, over the plants the band can hold")
    print("| controller | loop | E1 pass | E1 median / p90 RMSE cm | E2 pass | E2 median / p90 RMSE cm | lost |")
    print("|---|---|---|---|---|---|---|")
    for label, hz, e1, e2 in sorted(rows):
        f = lambda e: f"{e['rmse_m']['median'] * 100:.2f} / {e['rmse_m']['p90'] * 100:.2f}"  # noqa: E731
        print(f"| {label} | {hz} Hz | {e1['pass_rate_feasible'] * 100:.1f} % | {f(e1)} | "
              f"{e2['pass_rate_feasible'] * 100:.1f} % | {f(e2)} | "
              f"{max(e1['lost_rate_feasible'], e2['lost_rate_feasible']) * 100:.1f} % |")


if __name__ == "__main__":
    main()
