"""Does the faster loop help? E1-E3 at 20 Hz (paper.toml) and at the sensor's limit, 50 Hz
(paper50.toml: OSR 2048), for the ABC and the PID, and the same for the extended ABC (robust.toml
and robust.toml at 50 Hz, changed as paper50 changes paper: bench/sweep50.py), on the paper's
vehicle whose sensor samples at the loop rate.  Prints a table (asserts nothing); docs/results.md
holds a copy.

    python bench/loop50.py
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.profile import load_profile  # noqa: E402
from host.experiments import run_all  # noqa: E402
from host.plant import load_plant  # noqa: E402


def main() -> None:
    import tempfile

    from sweep50 import fifty  # noqa: E402  (bench/ is the script's directory)

    rows = []
    tmp = Path(tempfile.mkdtemp())
    for name in ("paper", "paper50", "robust", fifty("robust", tmp)):
        prof = load_profile(name)
        plant = load_plant().with_changes(sensor={"rate_hz": prof.rate_hz})
        m, _ = run_all(prof, plant, controllers={"ardusub-default": None}, quiet=True)
        e2 = {c: [m["E2"][c][f"T{k}"]["rmse_m"] * 100 for k in (1, 2, 3)] for c in ("ABC", "PID")}
        e3 = max(v["ABC_wic"]["last20s_max_abs_error_m"] for v in m["E3"].values()) * 100
        rows.append((prof.name, prof.rate_hz, m["E1"]["ABC_wic"]["all"]["rmse_m"] * 100,
                     m["E1"]["ABC_woc"]["all"]["rmse_m"] * 100, e2["ABC"], e2["PID"], e3))
    print("| profile | loop | E1 ABC wic / woc RMSE cm | E2 ABC T1/T2/T3 cm | E2 PID T1/T2/T3 cm | E3 worst last-20 s cm |")
    print("|---|---|---|---|---|---|")
    for name, hz, wic, woc, abc, pid, e3 in rows:
        f = lambda xs: " / ".join(f"{x:.2f}" for x in xs)  # noqa: E731
        print(f"| {name} | {hz:g} Hz | {wic:.2f} / {woc:.2f} | {f(abc)} | {f(pid)} | {e3:.2f} |")


if __name__ == "__main__":
    main()
