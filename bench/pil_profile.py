"""Where a controller step's instructions go on the emulated Cortex-M4, by source line.

    PYTHONPATH=. python bench/pil_profile.py [paper|robust|pid|rules25|woc|step] [--steps 300] [--top 25]

Runs the profile's ARM build (host/pil) on closed-loop inputs (host/verify.py's generator, seed 1),
counts the instructions executed at every address with a `UC_HOOK_CODE` hook over the second half
of the steps (instructions an IT block skips are not reported by that hook: docs/pil.md), and
attributes them through `arm-none-eabi-addr2line -i` (the chain of inlined functions): by ELF
function, by innermost inlined function and its caller, and by line of the generated
abc_controller.c (the innermost frame in that file, i.e. the statement an inlined primitive
belongs to).  Prints per-step averages; asserts nothing.
"""
from __future__ import annotations

import argparse
import bisect
import collections
import random
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.profile import load_profile  # noqa: E402
from codegen.profile_cases import variant_profiles  # noqa: E402
from host.pil.adapters import ArmController  # noqa: E402
from host.verify import closed_loop_inputs  # noqa: E402


def _profile(name: str):
    variants = variant_profiles()
    return variants[name] if name in variants else load_profile(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("profile", nargs="?", default="paper")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args(argv)
    from elftools.elf.elffile import ELFFile

    arm = ArmController(_profile(args.profile))
    m = arm.m
    m.counter = "python"
    m._set_mode("python")
    funcs = []
    with open(m.elf.path, "rb") as fh:
        for s in ELFFile(fh).get_section_by_name(".symtab").iter_symbols():
            if s["st_info"]["type"] == "STT_FUNC" and s["st_size"]:
                funcs.append((s["st_value"] & ~1, s["st_size"], s.name))
    funcs.sort()
    starts = [f[0] for f in funcs]
    per_addr: collections.Counter = collections.Counter()
    on = [False]

    def hook(uc, addr, size, ud):
        if on[0]:
            per_addr[addr] += 1

    h = m.uc.hook_add(m.uc_mod.UC_HOOK_CODE, hook)
    st = arm.init()
    gen = closed_loop_inputs(arm.profile, random.Random(1), args.steps)
    counted = 0
    try:
        zin = next(gen)
        for k in range(args.steps):
            on[0] = k >= args.steps // 2
            counted += on[0]
            arm.step(st, *zin)
            zin = gen.send(arm.to_fstate(st).pwm)
    except StopIteration:
        pass
    m.uc.hook_del(h)
    n = max(1, counted)
    by_func: collections.Counter = collections.Counter()
    for a, c in per_addr.items():
        i = bisect.bisect_right(starts, a) - 1
        by_func[funcs[i][2] if i >= 0 and a < funcs[i][0] + funcs[i][1] else hex(a)] += c
    addrs = sorted(per_addr)
    out = subprocess.run(["arm-none-eabi-addr2line", "-a", "-f", "-i", "-e", str(m.elf.path)]
                         + [hex(a) for a in addrs], capture_output=True, text=True, check=True).stdout.splitlines()
    by_inline: collections.Counter = collections.Counter()
    by_line: collections.Counter = collections.Counter()
    src_dir = Path(m.elf.path).parent / "generated"
    src = (src_dir / "abc_controller.c").read_text().splitlines() if (src_dir / "abc_controller.c").exists() else []
    i, cur, chain = 0, None, []

    def flush():
        if cur is None:
            return
        c = per_addr[cur]
        by_inline[" < ".join(f for f, _ in chain[:2])] += c
        ctl = [loc for _, loc in chain if "abc_controller.c" in loc]
        by_line[ctl[0].split(":")[-1].split(" ")[0] if ctl else (chain[0][0] if chain else "?")] += c

    while i < len(out):
        line = out[i]
        if line.startswith("0x"):
            flush()
            cur, chain = int(line, 16), []
            i += 1
            continue
        chain.append((line, out[i + 1]))
        i += 2
    flush()
    print(f"# {args.profile}: {sum(per_addr.values()) / n:.1f} instructions per step (UC_HOOK_CODE), "
          f"mean of {counted} closed-loop steps")
    print("\n## by function\n")
    for k, v in by_func.most_common(args.top):
        print(f"{v / n:8.1f}  {k}")
    print("\n## by innermost inlined function < its caller\n")
    for k, v in by_inline.most_common(args.top):
        print(f"{v / n:8.1f}  {k}")
    print("\n## by line of abc_controller.c\n")
    for k, v in by_line.most_common(args.top):
        text = src[int(k) - 1].strip()[:90] if k.isdigit() and int(k) <= len(src) else ""
        print(f"{v / n:8.1f}  {k:>5}  {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
