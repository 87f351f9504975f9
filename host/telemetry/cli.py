"""`abcdepth log` and `abcdepth plot`: argparse wiring over the telemetry package.

host/cli.py calls add_log_parser(sub) and add_plot_parser(sub) on its subparsers; each sets
func(args) -> int. Errors are TelemetryError (a ValueError) with one line; host/cli.py's main
turns them into `abcdepth: error: ...` and exit 2. `python -m host.telemetry log ...` runs the
same commands without host/cli.py (main() here handles errors the same way).  Nothing here
imports host.cli: the dependency goes one way, host/cli.py -> host.telemetry.cli.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

class FMT(argparse.ArgumentDefaultsHelpFormatter):
    """host/cli.py's formatter, without '(default: None)' / '(default: False)' on flags and optional values."""

    def _get_help_string(self, action):
        if action.default in (None, False, argparse.SUPPRESS):
            return action.help
        return super()._get_help_string(action)


def add_log_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "log", help="log the vehicle's MAVLink telemetry to CSV (and .tlog); send a set-point / arm / disarm",
        description="Log the vehicle's telemetry from a serial radio (or a pyserial URL) to CSV, one row per "
                    "ABCSTATE frame; or --replay a .tlog into the same CSV. Ctrl-C ends with a summary.",
        formatter_class=FMT)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", metavar="URL",
                     help="serial device or pyserial URL: /dev/ttyUSB0, a pty, socket://host:port, loop://")
    src.add_argument("--replay", metavar="FILE.tlog", help="decode a capture again instead of reading a port")
    p.add_argument("--baud", type=int, default=9600, help="serial speed (ignored by socket:// and loop://)")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="CSV, one row per ABCSTATE frame (overwritten)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="also write every frame as a MAVProxy .tlog (overwritten)")
    p.add_argument("--cal-out", metavar="FILE.csv",
                   help="also write the calibration record (DEBUG_FLOAT_ARRAY CALREC) as the CSV abcdepth calibrate "
                        "--from-log reads (time_s, depth_m, pwm_us; lost samples filled and marked), at the end")
    u = p.add_argument_group("uplink (sent right after connecting, each waits for its COMMAND_ACK)")
    u.add_argument("--setpoint", type=float, metavar="D", help="new depth set-point, m (down positive)")
    a = u.add_mutually_exclusive_group()
    a.add_argument("--arm", action="store_true", help="arm the thruster (sent after --setpoint)")
    a.add_argument("--disarm", action="store_true", help="disarm the thruster (sent before --setpoint)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--sysid", type=int, default=1, help="vehicle MAVLink system id (uplink target, rows logged)")
    p.add_argument("--compid", type=int, default=1, help="vehicle MAVLink component id (uplink target)")
    p.add_argument("--mavlink1", action="store_true",
                   help="also accept MAVLink 1 frames (the vehicle sends MAVLink 2; accepting v1 makes "
                        "false frames from noise likelier)")
    p.add_argument("--key", metavar="FILE",
                   help="MAVLink signing key (abcdepth keygen; mode 0600): sign the uplink, and log only downlink "
                        "frames signed with it (unsigned, wrongly signed, replayed, stale: counted, not logged)")
    p.add_argument("--fsync", action="store_true", help="fsync the CSV/.tlog after every row (power-loss safe)")
    p.add_argument("--law", metavar="FILE.py", help="a law file of your own: its state array is decoded too "
                   "(law_values column)")
    p.add_argument("--quiet", action="store_true", help="no status line and no vehicle STATUSTEXT echo")
    p.add_argument("--json-summary", action="store_true", help="print the summary as JSON on stdout at the end")
    p.set_defaults(func=cmd_log)
    return p


def add_keygen_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("keygen", help="make a MAVLink signing key (32 random bytes, file mode 0600)",
                              description="Write a new MAVLink 2 signing key: 32 random bytes from the OS, "
                                          "mode 0600; an existing file is never overwritten. Build it into "
                                          "the firmware with make firmware SIGNING_KEY=FILE and give it to "
                                          "abcdepth log --key FILE (docs/telemetry.md, Key handling).",
                              formatter_class=FMT)
    p.add_argument("--out", required=True, metavar="FILE", help="the key file to create")
    p.set_defaults(func=cmd_keygen)
    return p


def cmd_keygen(a) -> int:
    from .signing import key_id, keygen, read_key

    keygen(Path(a.out))
    print(f"abcdepth keygen: wrote a new key to {a.out} (mode 0600, key id {key_id(read_key(Path(a.out)))})",
          file=sys.stderr)
    return 0


def add_plot_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("plot", help="plot a telemetry CSV (from abcdepth log) to PNG",
                              description="Depth and set-point, error, PWM with the dead-zone and saturation, "
                                          "and the controller internals of a telemetry CSV.",
                              formatter_class=FMT)
    p.add_argument("csv", metavar="FILE.csv", help="CSV written by abcdepth log")
    p.add_argument("--out", metavar="FILE.png", help="PNG to write (default: FILE.csv with .png)")
    p.add_argument("--deadzone", nargs=2, type=float, metavar=("LO", "HI"), default=[1460.0, 1507.0],
                   help="thruster dead-zone band, µs")
    p.add_argument("--saturation", nargs=2, type=float, metavar=("LO", "HI"), default=[1434.5, 1532.5],
                   help="PWM saturation lines, µs")
    p.add_argument("--title", help="figure title (default: the CSV name)")
    p.set_defaults(func=cmd_plot)
    return p


def _commands(a):
    from .uplink import Command

    cmds = []
    if a.disarm:
        cmds.append(Command("disarm"))
    if a.setpoint is not None:
        cmds.append(Command("setpoint", float(a.setpoint)))
    if a.arm:
        cmds.append(Command("arm"))
    return cmds


def _validate_log(a) -> None:
    from .errors import TelemetryError

    if getattr(a, "law", None):
        from pathlib import Path

        from .writers import register_law

        if Path(a.law).suffix != ".py" or not Path(a.law).is_file():
            raise TelemetryError(f"--law {a.law}: no law file there; give the path of a .py law module")
        register_law(a.law)

    if a.replay is not None:
        for flag, given in (("--tlog", a.tlog is not None), ("--setpoint", a.setpoint is not None),
                            ("--mavlink1", a.mavlink1), ("--fsync", a.fsync), ("--key", a.key is not None),
                            ("--arm", a.arm), ("--disarm", a.disarm), ("--duration", a.duration is not None)):
            if given:
                raise TelemetryError(f"{flag} needs a live link (--port URL), not --replay")
        return
    if a.baud <= 0:
        raise TelemetryError(f"--baud {a.baud}: must be > 0, e.g. 9600")
    if a.setpoint is not None and not math.isfinite(a.setpoint):
        raise TelemetryError(f"--setpoint {a.setpoint}: must be a finite depth in m, e.g. 0.65")
    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        raise TelemetryError(f"--duration {a.duration}: must be > 0 s")
    for flag, v in (("--sysid", a.sysid), ("--compid", a.compid)):
        if not 1 <= v <= 255:
            raise TelemetryError(f"{flag} {v}: must be 1..255")


class _SigTerm:
    """SIGTERM and SIGHUP (the terminal closed, an ssh session dropped) end the logger like Ctrl-C
    (summary, exit 0), while it runs in the main thread."""

    def __enter__(self):
        self._old = self._old_int = self._old_hup = None
        try:
            self._old = signal.signal(signal.SIGTERM, self._raise)
            self._old_hup = signal.signal(signal.SIGHUP, self._raise)
            # a process started in the background inherits SIGINT ignored, and Python then
            # leaves it ignored: install Ctrl-C explicitly so SIGINT always ends the logger
            self._old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
        except ValueError:          # not the main thread
            pass
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        if self._old_hup is not None:
            signal.signal(signal.SIGHUP, self._old_hup)
        if self._old_int is not None:
            signal.signal(signal.SIGINT, self._old_int)
        return False


def cmd_log(a) -> int:
    from .link import LogOptions, TelemetryLogger
    from .replay import replay_tlog

    _validate_log(a)
    if a.replay is not None:
        summary = replay_tlog(Path(a.replay), Path(a.out), sysid=a.sysid,
                              cal_out=Path(a.cal_out) if a.cal_out else None)
    else:
        key = None
        if a.key is not None:
            from .signing import read_key

            key = read_key(Path(a.key))
        opts = LogOptions(port=a.port, out=Path(a.out), baud=a.baud, tlog=Path(a.tlog) if a.tlog else None,
                          commands=_commands(a), duration=a.duration, quiet=a.quiet, fsync=a.fsync,
                          target=(a.sysid, a.compid), accept_v1=a.mavlink1, key=key,
                          cal_out=Path(a.cal_out) if a.cal_out else None)
        logger = TelemetryLogger(opts)
        with _SigTerm():
            logger.open()
            summary = logger.run()
    print(summary.line(), file=sys.stderr)
    if a.json_summary:
        print(json.dumps(summary.as_json(), sort_keys=True))
    if not summary.commands_ok:
        bad = [f"{c.describe()}: {c.result}" for c in summary.commands if c.result != "accepted"]
        print(f"abcdepth log: uplink failed ({'; '.join(bad)})", file=sys.stderr)
        return 1
    return 0


def cmd_plot(a) -> int:
    from .errors import TelemetryError
    from .plot import plot_log

    for flag, (lo, hi) in (("--deadzone", a.deadzone), ("--saturation", a.saturation)):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise TelemetryError(f"{flag} {lo:g} {hi:g}: give LO < HI in µs")
    out = Path(a.out) if a.out else Path(a.csv).with_suffix(".png")
    n = plot_log(Path(a.csv), out, deadzone=tuple(a.deadzone), saturation=tuple(a.saturation), title=a.title)
    print(f"wrote {out} ({n} rows)", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """`abcdepth` with only the log and plot subcommands (what `python -m host.telemetry` parses)."""
    ap = argparse.ArgumentParser(prog="abcdepth", description="Telemetry logger and plots of the abc-depth vehicle.",
                                 formatter_class=FMT)
    ap.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_log_parser(sub)
    add_plot_parser(sub)
    add_keygen_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    """`python -m host.telemetry log|plot ...`: the same as `abcdepth log|plot ...`, errors included
    (one line `abcdepth: error: ...` and exit 2; Ctrl-C exit 130; tracebacks only with --debug)."""
    from host.run_command import run_command

    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
