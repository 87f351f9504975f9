"""The law language's figures, per bundled law module: saturating operations and instructions per step
on the emulated Cortex-M4, before (the hand-written law at BEFORE, when this is a git checkout that has
it) and after (the law module); and the round-off bound against 100,000 random states.

Run: python bench/law_bench.py [--samples N] [--steps N]   (make bench runs it)
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: per law, the last commit with its hand-written form (the PID: FixedPID, abc_controller_pid.c.j2; the ABC
#: and the extended ABC: FixedABC, FixedABCX, F32ABC, abc_controller*.c.j2); laws born as modules have none
BEFORE = {"pid": "ea45782", "abc": "0e0c05a"}
SAT_CALL = re.compile(r"abcq_(mul_q|add_sat|sub_sat|sat32|div_q|sat_range)\(|\blift\(")


def saturating_ops(c_text: str) -> int:
    """Saturating calls in the step's functions (the helpers' own definitions left out)."""
    body = []
    keep = False
    for line in c_text.splitlines():
        if re.match(r"^(static void (estimator|reference|control|integrate|surface|fuzzy|adapt)\b|void abc_step\()", line):
            keep = True
        if keep:
            body.append(line)
            if line.startswith("}"):
                keep = False
    return len(SAT_CALL.findall("\n".join(body)))


def arm_instructions(env_path: str | None, profile: str, steps: int) -> dict | None:
    env = dict(os.environ)
    if env_path:
        env["PYTHONPATH"] = env_path
    r = subprocess.run([sys.executable, "-m", "host.cli", "verify", "--profile", profile, "--target", "arm",
                        "--steps", str(steps), "--json"], capture_output=True, text=True, env=env,
                       cwd=env_path or str(ROOT))
    if r.returncode != 0:
        return None
    doc = json.loads(r.stdout)
    return doc.get("instructions_per_step")


ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Os", "-std=c99",
             "-ffunction-sections", "-fdata-sections", "-ffp-contract=off", "-fno-math-errno"]


def object_bytes(files: dict) -> int | None:
    """text + data of abc_controller.c compiled as the firmware compiles it, from {name: text} (the
    generated directory), or None without arm-none-eabi-gcc."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in files.items():
            (Path(tmp) / name).write_text(text)
        obj = Path(tmp) / "c.o"
        try:
            subprocess.run(["arm-none-eabi-gcc", *ARM_FLAGS, "-I", tmp, "-c", str(Path(tmp) / "abc_controller.c"),
                            "-o", str(obj)], check=True, capture_output=True)
            out = subprocess.run(["arm-none-eabi-size", str(obj)], check=True, capture_output=True, text=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
    text, data = out.splitlines()[1].split()[:2]
    return int(text) + int(data)


def before_files(law: str, profile: str) -> dict | None:
    """The generated directory of the hand-written law at BEFORE (its goldens), or None."""
    if law not in BEFORE:
        return None
    try:
        names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", BEFORE[law], f"tests/golden/{profile}/fixed/"],
                               capture_output=True, text=True, check=True).stdout.split()
        files = {Path(n).name: subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE[law]}:{n}"], capture_output=True,
                                              text=True, check=True).stdout for n in names}
        files["abc_fixed.h"] = subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE[law]}:codegen/c/abc_fixed.h"],
                                              capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    return files


def before(law: str, profile: str, steps: int):
    """(saturating ops, instructions) of the hand-written law at BEFORE, or None (a law born as a module,
    or outside a git checkout)."""
    if law not in BEFORE:
        return None
    try:
        old_c = subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE[law]}:tests/golden/{profile}/fixed/abc_controller.c"],
                               capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "before"
        ok = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), BEFORE[law]],
                            capture_output=True).returncode == 0
        ins = arm_instructions(str(wt), profile, steps) if ok else None
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
    return saturating_ops(old_c), ins


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=20_000)
    a = ap.parse_args()
    from codegen.generate import render
    from codegen.law.design import fixed_design
    from codegen.law.roundoff import report
    from codegen.law.trace import load_module
    from codegen.laws import BUNDLED
    from codegen.profile import load_profile

    print("| law | saturating ops before | after | instructions/step before (min/median/max) | after "
          "| controller object bytes (text + data) before | after |")
    print("|---|---|---|---|---|---|---|")
    cases = [(law, prof) for law in BUNDLED
             for prof in getattr(load_module(law), "PROFILES", (getattr(load_module(law), "PROFILE", law),))]
    for law, prof in cases:
        p = load_profile(prof)
        files = render(p)
        after_sat = saturating_ops(files["abc_controller.c"])
        old_files = before_files(law, prof)
        ob_before = object_bytes(old_files) if old_files else None
        ob_after = object_bytes({**files, "abc_fixed.h": (ROOT / "codegen" / "c" / "abc_fixed.h").read_text()})
        after_ins = arm_instructions(None, prof, a.steps)
        b = before(law, prof, a.steps)
        fmt = lambda d: f"{d['min']}/{d['median']}/{d['max']}" if d else "n/a"  # noqa: E731
        print(f"| {law} ({prof}) | {b[0] if b else 'n/a'} | {after_sat} | {fmt(b[1]) if b else 'n/a'} | "
              f"{fmt(after_ins)} | {ob_before or 'n/a'} | {ob_after or 'n/a'} |", flush=True)
    print()
    for law, prof in cases:
        F = fixed_design(load_profile(prof), law)
        print(f"round-off, {law} on {prof} ({a.samples} states along random input sequences, gains random in their boxes):")
        print("| field | bound | largest seen | bound / seen |")
        print("|---|---|---|---|")
        for r in report(F, a.samples, seed=2):
            ratio = f"{r['ratio']:.2f}" if r["ratio"] != float("inf") else "-"
            print(f"| {r['field']} | {r['bound']:.4g} | {r['seen']:.4g} | {ratio} |{'' if r['holds'] else ' EXCEEDED'}")
        print()


if __name__ == "__main__":
    main()
