"""The virtual board's CLI pieces: `abcdepth board`, and the bodies of `sim --controller elf`."""
from __future__ import annotations

import argparse
import json
import sys

from host.cli_args import number


def simulate_elf_cli(a, prof, plant, sched):
    from .loop import require_elf, simulate_elf

    elf = require_elf(a.elf)
    print(f"sim: {elf.name} on the virtual STM32F429 ({a.duration:g} s after {prof.firmware['arming_s']:g} s arming)",
          file=sys.stderr)
    from .core import Stop
    from .elf import VBoardError

    try:
        return simulate_elf(prof, plant, a.initial_depth, sched, a.duration, warmup=a.warmup, elf=elf)
    except Stop as exc:
        raise VBoardError(f"the image stopped on the virtual board: {exc}") from None


def cmd_board(a) -> int:
    from codegen.profile import load_profile

    from .board import VirtualBoard, check_problems
    from .elf import VBoardError
    from .loop import require_elf

    prof = load_profile(a.profile)
    elf = require_elf(a.elf)
    if a.pty:
        if a.check or a.json:
            raise VBoardError("--pty with --check or --json: --pty runs the board for a serial client; "
                              "give one or the other")
        from .pty_bridge import cmd_board_pty

        return cmd_board_pty(a, prof, elf)
    if a.no_sensor or a.duration is not None:
        raise VBoardError("--no-sensor and --duration are for --pty: add --pty")
    b = VirtualBoard(elf, water=lambda: (prof.sensor["surface_pressure_pa"] + 5000.0, 1500),
                     sensor_model=prof.sensor["model"])
    from .core import Stop

    try:
        fig = b.check()
    except Stop as exc:
        print(f"board: the image stopped: {exc}")
        return 1
    problems = check_problems(fig, prof, b) if a.check else []
    if a.json:
        print(json.dumps(fig))
    else:
        for k, v in fig.items():
            print(f"{k}: {v}")
    for n in b.notes():
        if "clock off" in n:
            print(f"board: note: {n}", file=sys.stderr)
    for p in problems:
        print(f"board: {p}")
    if problems:
        return 1
    if a.check:
        print(f"board: {elf.name}: every figure within the profile's values", file=sys.stderr)
    return 0


def add_board_parser(sub) -> None:
    b = sub.add_parser("board", help="boot the flashed image on the virtual STM32F429 and report what its registers set up",
                       formatter_class=argparse.HelpFormatter)
    b.add_argument("--elf", default=None, help="firmware image (default: build/firmware/abc-depth.elf)")
    b.add_argument("--profile", default="paper", help="controller profile the figures are checked against (default: paper)")
    b.add_argument("--check", action="store_true", help="exit 1, one line per figure outside the profile's values")
    b.add_argument("--json", action="store_true", help="the figures as JSON on stdout")
    b.add_argument("--pty", action="store_true",
                   help="run the image with USART1 on a new pty, print its name on stdout and serve it until stopped "
                        "(a serial client: abcdepth pil/hil/log --port NAME)")
    b.add_argument("--speed", type=number(0, 1000), default=1.0,
                   help="with --pty: board time at most this many times wall time; 0: as fast as it goes, waiting "
                        "for the client while the UART is idle")
    b.add_argument("--duration", type=number(0, lo_open=True, what="s"), default=None,
                   help="with --pty: stop after this many seconds of board time (default: until Ctrl-C)")
    b.add_argument("--no-sensor", action="store_true", help="with --pty: no MS5837 on I2C1 (its address is NACKed)")
    b.add_argument("--cpi", type=number(1, 16, integer=True), default=1,
                   help="cycles per instruction of the emulated core (DWT_CYCCNT and time follow it)")
    b.set_defaults(func=cmd_board)
