"""`abcdepth pil`: build the board's PIL image (--build, what `make pil-image` runs), or run PIL on a board
behind --port (a serial device, or the pty of `abcdepth board --elf IMAGE --pty`)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from codegen.profile import ProfileError


def cmd_pil(a) -> int:
    from host.cli import _load_profile

    prof = _load_profile(a)
    if a.build:
        if a.port:
            raise ProfileError("pil: give --build (build the image) or --port PORT (run on the board), not both")
        from .errors import PilError
        from .serial_build import build_serial_image

        try:
            im = build_serial_image(prof, baud=a.baud)
        except PilError as exc:
            raise ProfileError(f"pil --build: {str(exc).strip().splitlines()[0]}") from None
        print(im.elf)
        print(f"pil: {im.elf.name} for profile {prof.name} (generated sources {im.sources_hash}), USART1 at {im.baud} "
              f"baud; flash it: st-flash --reset write {im.elf.with_suffix('.bin')} 0x08000000", file=sys.stderr)
        return 0
    if not a.port:
        raise ProfileError("pil: give --port PORT (the board's serial device, or abcdepth board --pty's pty), "
                           "or --build to build the image")
    out = Path(a.out) if a.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise ProfileError(f"pil: --out {out}: is a file; give a directory")
    from .serial_link import Link, LinkStopped, PilSession, open_port, write_outputs

    ser = open_port(a.port, a.baud)
    link = Link(ser, timeout=a.timeout, give_up=a.give_up)
    s = PilSession(prof, link, a.port)
    title = f"PIL on {a.port}: profile {prof.name}"
    try:
        info = s.hello()
        print(f"pil: board on {a.port}: {info['state_bytes']} B of state, HCLK {info['hclk_hz'] / 1e6:g} MHz, "
              f"DWT_CYCCNT {'on' if info['cyccnt'] else 'OFF'}, generated sources {info['sources_hash']}", file=sys.stderr)

        def progress(r):
            if not a.json and r.state_checks % 100 == 0:
                sys.stderr.write(f"\rpil: {r.steps} steps, {link.resent} resent")
                sys.stderr.flush()

        res = s.run(a.steps, seed=a.seed, runs=a.runs, full_every=a.full_every, progress=progress)
        if not a.json:
            sys.stderr.write("\n")
    except LinkStopped as exc:
        res = s.res
        res.stopped = str(exc)
        res.link = s.link_counts()
        paths = write_outputs(res, out, title)
        kept = f"; partial results ({res.steps} steps) in {paths[0]}" if paths else \
            f" after {res.steps} steps (give --out DIR to keep partial results)"
        raise ProfileError(f"pil: --port {a.port}: the link stopped: {exc}{kept}") from None
    finally:
        ser.close()
    res.link = s.link_counts()
    paths = write_outputs(res, out, title)
    doc = res.as_json()
    if a.json:
        import json

        print(json.dumps(doc))
    lk = res.link
    resent = ", ".join(f"{n} {k}" for k, n in lk["resent_by_request"].items()) or "nothing"
    if res.mismatch:
        m = res.mismatch
        print(f"pil: MISMATCH in {m['run']} at step {m['step']}: signal {m['signal']}: {m['values']} "
              f"({m['lsb']} LSB)", file=sys.stderr)
        return 1
    cyc = doc.get("cycles_per_step", {})
    print(f"pil: {res.steps} steps in {res.runs} runs on the board, {res.max_lsb_diff} {s.v.unit} difference "
          f"({res.state_checks} state CRCs, {res.full_reads} whole states, {res.init_checks} inits, "
          f"{res.gain_changes} gain changes); cycles per step {cyc.get('min')}/{cyc.get('median')}/{cyc.get('max')} "
          f"(min/median/max, DWT_CYCCNT); link: {lk['requests']} requests, resent {resent}, "
          f"{lk['bad_frames']} bad frames dropped, {lk['stale_replies']} stale replies ignored"
          + (f"; {', '.join(str(p) for p in paths)}" if paths else ""), file=sys.stderr)
    return 0


def add_pil_parser(sub) -> None:
    from host.cli import _law_arg
    from host.cli_args import RUNS, STEPS, number

    from .serial_build import DEFAULT_BAUD

    p = sub.add_parser("pil", help="processor in the loop on the board over its serial port (or build its image)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--profile", default="paper", help="controller profile: path or bundled name")
    _law_arg(p)
    p.add_argument("--port", default=None, help="the board's serial device or pyserial URL (/dev/ttyUSB0, a pty of "
                                                "abcdepth board --pty)")
    p.add_argument("--build", action="store_true", help="build the PIL image for the profile and print its path "
                                                        "(make pil-image)")
    p.add_argument("--baud", type=number(1200, 4_000_000, integer=True), default=DEFAULT_BAUD,
                   help="serial speed (the image is built for it)")
    p.add_argument("--steps", type=STEPS, default=20000)
    p.add_argument("--runs", type=RUNS, default=None, help="number of runs (default: steps / 2000, 2..40)")
    p.add_argument("--seed", type=number(0, 2**63 - 1, integer=True), default=1)
    p.add_argument("--full-every", type=number(1, 10**6, integer=True), default=50,
                   help="read the whole state back every N requests (a CRC-32 of it comes with every reply)")
    p.add_argument("--timeout", type=number(0.01, 60, what="s"), default=1.0,
                   help="resend a request whose reply has not come within this time")
    p.add_argument("--give-up", type=number(0.1, 3600, what="s"), default=20.0,
                   help="the link is dead after this long without a reply: stop, keep the partial results")
    p.add_argument("--out", default=None, help="directory for pil.json and pil_cycles.png (the cycle histogram)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_pil)
