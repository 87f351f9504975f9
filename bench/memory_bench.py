"""Flash and static RAM of the firmware image per module, and the stack's call-graph bound (issue 15:
static RAM <= 8 KiB, flash <= 24 KiB).  Builds the default profile's image; prints (asserts nothing).

    python bench/memory_bench.py [--profile NAME] [--signing]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.generate import generate  # noqa: E402
from codegen.profile import load_profile  # noqa: E402
from codegen.resources import firmware_dir  # noqa: E402
from codegen.telemetry import generate_mavlink  # noqa: E402
from host.memory_map import read_map, table, totals  # noqa: E402
from host.stack_usage import analyse  # noqa: E402

RAM_TARGET, FLASH_TARGET = 8 * 1024, 24 * 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="paper")
    ap.add_argument("--signing", action="store_true", help="build MAVLink signing in (a throwaway key)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        generate(load_profile(a.profile), d / "generated")
        mav = generate_mavlink(d / "mavlink")
        extra = []
        if a.signing:
            from host.telemetry.signing import c_header

            (d / "signing").mkdir()
            (d / "signing" / "abc_signing_key.h").write_text(c_header(os.urandom(32)))
            extra = [f"SIGNING={d / 'signing'}"]
        subprocess.run(["make", "-s", "-C", str(firmware_dir()), "firmware", f"BUILD={d / 'fw'}",
                        f"GEN={d / 'generated'}", f"MAVLINK={mav}", *extra], check=True, stdout=subprocess.DEVNULL)
        elf = d / "fw" / "abc-depth.elf"
        rows = read_map(elf.with_suffix(".map"))
        t = totals(rows)
        st = analyse(d / "fw" / "fw", elf, firmware_dir() / "board" / "board_config.h")
    print(f"firmware image, profile {a.profile}{', signing' if a.signing else ''}:")
    print(table(rows))
    print()
    print(f"static SRAM {t['sram']:,} B of {RAM_TARGET:,} ({'met' if t['sram'] <= RAM_TARGET else 'MISSED'}); "
          f"flash {t['flash']:,} B of {FLASH_TARGET:,} ({'met' if t['flash'] <= FLASH_TARGET else 'MISSED'}); "
          f"CCM {t['ccm']} B")
    print(f"stack: {st['stack_bytes']:,} B; call-graph bound {st['worst_case_bytes']:,} B "
          f"(main {st['main']['bytes']:,} B + {len(st['interrupts'])} preemption levels), margin {st['margin_bytes']:,} B")
    print("deepest path: " + " -> ".join(st["main"]["path"]))


if __name__ == "__main__":
    main()
