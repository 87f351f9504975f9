"""Command line: a thin layer over the library; one place where errors become exit codes."""
from __future__ import annotations

import os

# numpy's OpenBLAS starts one thread per core for the calibration fit's small least-squares problems, which
# made the fit about 9x slower on 2 cores (measured); one thread, unless the user chose otherwise.  Set before
# anything imports numpy (host/__init__.py and codegen/__init__.py import nothing).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path

from codegen.profile import ProfileError, load_profile
from codegen.variants import NUMERICS
from host.controllers import NAMES as CONTROLLER_NAMES
from host.controllers import is_firmware, make_controller
from host.cli_args import (DEPTH, DURATION, RUNS, SPEED, STEPS, WARMUP, Parser, atomic_path, check_output, dumps,
                           number)
from host.run_command import run_command

def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--profile", default="paper", help="controller profile: path or bundled name (default: %(default)s)")
    g.add_argument("--plant", default="paper_vehicle", help="plant file: path or bundled name (default: %(default)s)")
    _law_arg(g)


def _law_arg(g) -> None:
    g.add_argument("--law", default=None, metavar="PATH",
                   help="a law file of your own (docs/laws.md): the profile flies it instead of its controller")


def _load_profile(a):
    """The --profile, with --law (when given) as its law."""
    return with_law(load_profile(a.profile), getattr(a, "law", None))


def with_law(prof, law):
    if not law:
        return prof
    path = Path(law)
    if path.suffix != ".py" or not path.is_file():
        raise ProfileError(f"--law {law}: no law file there; give the path of a .py law module (docs/laws.md)")
    return prof.with_changes(law=str(path.resolve()))


def cmd_sim(a) -> int:
    from host.metrics import last_max_abs_error, window_metrics
    from host.plant import load_plant
    from host.sim import parse_gain_change, parse_setpoint, simulate

    prof, plant = _load_profile(a), load_plant(a.plant)
    if a.set_gain and (a.controller == "elf" or is_firmware(a.controller)):
        raise ValueError(f"--set-gain needs a controller, not the whole firmware (got {a.controller}); "
                         "use abc, pid, c, c-f32, fixed, ...")
    for x in a.set_gain or ():
        parse_gain_change(x)   # a bad one: one line before any work
    check_output(a.out, "--out")
    check_output(a.plot, "--plot")
    from host import preview as pv

    changes = pv.cli_changes(a.schedule, a.setpoint, prof, a.preview)
    if changes is not None and (a.controller == "elf" or is_firmware(a.controller)):
        raise ValueError(f"--schedule / --preview need a controller the host steps (got {a.controller}): the "
                         "firmware has no schedule table yet; use abc, pid, law, c, fixed, ...")
    sched = parse_setpoint(a.setpoint if a.setpoint is not None else "0.65")
    pre = None
    if changes is not None:
        env = pv.envelope(prof, plant)
        pre = pv.make_preview(changes, prof, plant, a.initial_depth, a.duration, known=a.preview, env=env)
        if a.preview:
            prof = pv.preview_profile(prof, env)
    fault_report = None
    if a.fault:
        from host.faults import parse_faults

        specs = parse_faults(a.fault)   # a bad SPEC: ValueError before any work
        if not is_firmware(a.controller):
            raise ValueError(f"--fault needs --controller firmware or firmware-woc (got {a.controller})")
    if a.controller == "elf":
        from host.vboard.cli import simulate_elf_cli

        run = simulate_elf_cli(a, prof, plant, sched)
    elif is_firmware(a.controller):
        from host.firmware_sim import simulate_firmware

        fprof = prof.with_changes(thruster={"deadzone_compensation": a.controller == "firmware"})
        if a.fault:
            from host.faults import simulate_with_faults

            run, fault_report = simulate_with_faults(fprof, plant, a.initial_depth, sched, a.duration, specs,
                                                     warmup=a.warmup)
        else:
            run = simulate_firmware(fprof, plant, a.initial_depth, sched, a.duration, warmup=a.warmup)
    else:
        run = simulate(prof, plant, make_controller(a.controller, prof), a.initial_depth, sched, a.duration,
                       warmup=a.warmup, gain_changes=[parse_gain_change(x) for x in a.set_gain or ()], preview=pre)
    if a.out:
        with atomic_path(a.out) as tmp:
            run.write_csv(tmp)
        print(f"wrote {a.out}", file=sys.stderr)
    if a.plot:
        from host.plots import plot_run

        with atomic_path(a.plot) as tmp:
            plot_run(run, prof, tmp)
        print(f"wrote {a.plot}", file=sys.stderr)
    m = window_metrics(run, 0.0, a.duration, a.initial_depth)
    m["last20s_max_abs_error_m"] = last_max_abs_error(run)
    if fault_report is not None:
        m.update(fault_report)
    if a.json:
        print(dumps(m))
    else:
        print(f"{a.controller}: RMSE {m['rmse_m'] * 100:.2f} cm, IA {m['ia_m']:.2f} m, last 20 s max |e| "
              f"{m['last20s_max_abs_error_m'] * 100:.2f} cm, PWM {m['pwm_min_us']:.1f}..{m['pwm_max_us']:.1f} µs",
              file=sys.stderr)
    return 0


def cmd_experiments(a) -> int:
    from host.experiments import WARMUP_S, run_all, write_outputs
    from host.plant import load_plant

    prof, plant = _load_profile(a), load_plant(a.plant)
    check_output(a.out, "--out", is_dir=True)
    out = Path(a.out)
    ctls, note = None, "Python float64 reference"
    if a.controller == "c":
        ctls = {"abc": make_controller("c", prof), "abc-woc": make_controller("c-woc", prof)}
        note = "generated fixed-point C (host build) for ABC; PID and ArduSub in Python"
    pctls, own = None, None
    if a.schedule and not a.preview:
        raise ValueError("--schedule needs --preview here (the schedule is flown both ways, known and not)")
    if a.preview:
        from host import preview as pv

        env = pv.envelope(prof, plant)
        pprof = pv.preview_profile(prof, env)   # a bad [preview] or schedule: one line before any run
        if a.schedule:
            own = pv.check(pv.load_schedule(a.schedule), prof, env)
        if a.controller == "c":
            pctls = {"abc": make_controller("c", pprof)}
    metrics, runs = run_all(prof, plant, controllers=ctls, warmup=WARMUP_S if a.warmup is None else a.warmup,
                            preview=a.preview, preview_controllers=pctls, schedule=own)
    rep = write_outputs(out, metrics, runs, prof, plant, controller_note=note)
    print(f"report: {rep}", file=sys.stderr)
    print(str(rep))
    return 0


def cmd_generate(a) -> int:
    from codegen.generate import generate

    paths = generate(_profile_numeric(a), Path(a.out))
    for p in paths:
        print(p)
    print(f"generated {len(paths)} files in {a.out}", file=sys.stderr)
    return 0


def _profile_numeric(a):
    """The --profile, with --numeric (when given) replacing its numeric key, and --law its law."""
    prof = _load_profile(a)
    return prof.with_changes(numeric=a.numeric) if a.numeric else prof


def _verify_arm(a) -> int:
    import shutil

    if shutil.which("arm-none-eabi-gcc") is None:
        raise ProfileError("--target arm needs arm-none-eabi-gcc (Debian: apt-get install gcc-arm-none-eabi "
                           "libnewlib-arm-none-eabi)")
    from codegen.errors import require_extra

    require_extra("pil", "unicorn", "elftools", what="--target arm")
    from codegen.variants import variant_for
    from host.pil import verify_arm

    prof = _profile_numeric(a)
    v = variant_for(prof)
    res = verify_arm(prof, a.steps, seed=a.seed, runs=a.runs)
    if a.json:
        print(dumps(res))
    m = res.get("mismatch")
    if m:
        print(f"verify: MISMATCH at step {m.get('step')}: signal {m.get('signal')}: {m.get('values')}; "
              f"last inputs: {m.get('inputs')}", file=sys.stderr)
        return 1
    if res.get("saturation_events"):
        print(f"verify: {res['saturation_events']} saturation events: the formats did not hold", file=sys.stderr)
        return 1
    ips, cyc = res["instructions_per_step"], res.get("cycles_per_step")
    cycles = f", cycles (estimate) {cyc['min']}/{cyc['median']}/{cyc['max']}" if cyc else ""
    print(f"verify: {res['steps']} steps on the emulated Cortex-M4, 0 {v.unit} difference ({v.twin_label}, host C, "
          f"ARM C); instructions per step {ips['min']}/{ips['median']}/{ips['max']} (min/median/max){cycles}, "
          f"stack {res['stack_bytes']} B; {res['gain_changes']} gain changes inside the box, "
          f"{res['gain_refusals']} outside it refused", file=sys.stderr)
    return 0


def cmd_verify(a) -> int:
    from codegen.variants import variant_for
    from host.verify import verify

    prof = _profile_numeric(a)
    v = variant_for(prof)
    if a.target == "arm":
        if not v.on_arm:  # pragma: no cover - every bundled variant runs there today
            raise ProfileError(f"--target arm does not run the {v.numeric} {v.law} variant yet; use --target host, "
                               f"or a profile with numeric = fixed and controller = abc")
        return _verify_arm(a)
    res = verify(prof, a.steps, runs=a.runs, seed=a.seed, sanitize=a.sanitize, progress=not a.json)
    if a.json:
        print(dumps(res.as_json()))
    if res.mismatch:
        m = res.mismatch
        twin = v.twin_label
        print(f"verify: MISMATCH in {m.run} at step {m.step}: signal {m.signal}: {twin}="
              f"{m.values[twin]} c_host={m.values['c_host']}; last inputs (depth_um, setpoint_um): "
              f"{m.inputs}", file=sys.stderr)
        return 1
    if res.saturation_events:
        print(f"verify: {res.saturation_events} saturation events: the formats did not hold", file=sys.stderr)
        return 1
    print(f"verify: {res.steps} steps in {res.runs} runs, 0 {v.unit} difference on {len(res.signals)} signals, "
          f"0 saturation events ({res.input_clamps} inputs clamped to the sensor range); {res.gain_changes} gain "
          f"changes inside the box, {res.gain_refusals} outside it refused", file=sys.stderr)
    return 0


def check_param_file(path: str, board: str) -> str:
    """--param-file: a file the parameter flash lives in (created when missing); one line if it cannot be."""
    import os

    from host.vehicle import param_flash_bytes

    size = param_flash_bytes(board)
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ProfileError(f"--param-file {path}: directory {parent} does not exist; create it or give another path")
    if os.path.isdir(path):
        raise ProfileError(f"--param-file {path}: is a directory; give a file name")
    if os.path.exists(path) and os.path.getsize(path) not in (0, size):
        raise ProfileError(f"--param-file {path}: {os.path.getsize(path)} bytes, not the {size} of the --board {board} "
                           f"parameter flash (a file of another board?); give a new path")
    return path


def cmd_vehicle(a) -> int:
    from host.plant import load_plant
    from host.sim import parse_setpoint
    from host.vehicle import PtyPort, SerialPort, fw_baud, run_vehicle

    prof, plant = _load_profile(a), load_plant(a.plant)
    if (a.port is None) == (not a.pty):
        raise ProfileError("give exactly one of --port URL or --pty")
    faults = None
    if a.fault:
        from host.faults import parse_faults

        faults = parse_faults(a.fault)   # a bad SPEC: one line before any work
        if a.board == "elf":
            raise ProfileError("--fault with --board elf: fault injection is for the host build (--board host)")
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C even when started in the background
    if a.board == "elf":
        from host.vboard.loop import require_elf

        require_elf(a.elf)
        if a.key:
            raise ProfileError("--key with --board elf: build the key into the image (make firmware "
                               "SIGNING_KEY=FILE); --key is for the host build")
    key = None
    if a.key:
        from host.telemetry.signing import key_id, read_key

        key = read_key(a.key)
    param_file = check_param_file(a.param_file, a.board) if a.param_file else None
    if a.board != "elf":   # compile (or find cached) the host build first: a client that connects to the
        from host.firmware_sim import build   # printed port then finds the vehicle running, not compiling

        build(prof, key=key)
    baud = a.baud or fw_baud(prof)
    port = PtyPort() if a.pty else SerialPort(a.port, baud)
    print(port.name, flush=True)
    print(f"vehicle: MAVLink on {port.name} (system {prof.telemetry['system_id']}), speed x{a.speed:g}"
          f"{'' if a.duration else ', until stopped (Ctrl-C)'}"
          f"{f', signing (key {key_id(key)})' if key else ', not signing (no --key)'}", file=sys.stderr, flush=True)
    try:
        if a.board == "elf":
            from host.vboard.loop import run_vehicle_elf

            res = run_vehicle_elf(prof, plant, port, a.initial_depth, parse_setpoint(a.setpoint), a.duration, a.speed,
                                  elf=require_elf(a.elf), out_csv=a.out, param_file=param_file)
        else:
            res = run_vehicle(prof, plant, port, a.initial_depth, parse_setpoint(a.setpoint), a.duration, a.speed,
                              a.out, key=key, param_file=param_file, faults=faults)
    except KeyboardInterrupt:   # while the firmware was still building
        print("vehicle: stopped", file=sys.stderr)
        return 0
    finally:
        port.close()
    if res.get("interrupted"):
        print("vehicle: stopped", file=sys.stderr)
    print(f"vehicle: {res['frames_sent']} frames sent ({res['bytes_sent']} B), {res['uplink_frames']} uplink frames, "
          f"{res['acks']} acks, {res['refused']} refused", file=sys.stderr)
    if res.get("uplink_refused"):
        print("vehicle: uplink commands refused: " + ", ".join(f"{n} {k}" for k, n in res["uplink_refused"].items() if n),
              file=sys.stderr)
    return 0


def cmd_sweep(a) -> int:
    from host.sweep.cli import run

    return run(a)


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="abcdepth", description="Adaptive bounded depth control: reference, simulation, experiments.",
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=Parser)

    s = sub.add_parser("sim", help="run one closed loop", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _common(s)
    s.add_argument("--controller", choices=CONTROLLER_NAMES + ("elf",), default="abc",
                   help="c / c-woc: the generated C (host build); fixed: the Python fixed-point twin; "
                        "c-f32 / c-f32-woc / f32: the float32 variant (generated C / its Python twin); "
                        "firmware / firmware-woc: the whole firmware application (host port, MS5837 model); "
                        "elf: the flashed image on the virtual STM32F429 board (--elf)")
    s.add_argument("--elf", default=None, help="firmware image for --controller elf (default: build/firmware/abc-depth.elf)")
    s.add_argument("--initial-depth", type=DEPTH, default=0.5, help="z(0), m")
    s.add_argument("--setpoint", default=None, help="depth in m, or time:depth pairs, e.g. 0:0.5,10:0.65 (default 0.65)")
    s.add_argument("--schedule", default=None, metavar="FILE",
                   help="a schedule of steps and ramps, TOML [[change]] tables (docs/preview.md)")
    s.add_argument("--preview", action="store_true",
                   help="the schedule (--setpoint pairs, --schedule, or the profile's) is known ahead: fly the preview "
                        "generator's plan, which starts each move before its change (docs/preview.md)")
    s.add_argument("--duration", type=DURATION, default=85.0, help="s")
    s.add_argument("--warmup", type=WARMUP, default=0.0, help="depth hold at z(0) before t = 0, s")
    s.add_argument("--fault", action="append", metavar="SPEC",
                   help="inject a sensor fault (firmware only; repeatable): nack@T+D, nack-rate@P[:SEED], "
                        "outlier@T:DZ, bitflip@T:B[:D1|D2], stuck@T+D, zero@T+D, ones@T+D (T, D s from t = 0; "
                        "DZ m); docs/firmware.md")
    s.add_argument("--set-gain", action="append", metavar="T:PARAM=VALUE",
                   help="set a tunable gain ([tunable]) from run time T s on, e.g. 20:ABC_LAMBDA=0.9 (repeatable; "
                        "refused outside its box); docs/model.md, \"Tunable gains\"")
    o = s.add_argument_group("output")
    o.add_argument("--out", help="CSV of the run")
    o.add_argument("--plot", help="PNG of the run")
    o.add_argument("--json", action="store_true", help="metrics as JSON on stdout")
    s.set_defaults(func=cmd_sim)

    e = sub.add_parser("experiments", help="run E1-E3 and write metrics.json, figures and report.md",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _common(e)
    e.add_argument("--out", default="out/experiments", help="output directory")
    e.add_argument("--warmup", type=WARMUP, default=None, help="depth hold before each run, s (default 120)")
    e.add_argument("--controller", choices=("python", "c"), default="python",
                   help="ABC implementation: the float64 reference or the generated C")
    e.add_argument("--preview", action="store_true",
                   help="also E2 with its schedule known ahead and E5 (a scheduled dive of steps and ramps) both ways "
                        "(docs/preview.md)")
    e.add_argument("--schedule", default=None, metavar="FILE",
                   help="with --preview: one more experiment, this schedule ([[change]] tables) both ways")
    e.set_defaults(func=cmd_experiments)

    g = sub.add_parser("generate", help="render the controller into C (fixed point, or float32 with --numeric f32)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g.add_argument("--profile", default="paper", help="controller profile: path or bundled name")
    _law_arg(g)
    g.add_argument("--out", default="build/generated", help="output directory")
    g.add_argument("--numeric", choices=NUMERICS, default=None,
                   help="override the profile's numeric variant: fixed (Q formats) or f32 (float32, for the M4F's FPU)")
    g.set_defaults(func=cmd_generate)

    v = sub.add_parser("verify", help="lockstep: Python fixed twin vs the generated C, every signal, every step",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    v.add_argument("--profile", default="paper", help="controller profile: path or bundled name")
    _law_arg(v)
    v.add_argument("--steps", type=STEPS, default=20000)
    v.add_argument("--runs", type=RUNS, default=None, help="number of runs (default: steps / 2000, 2..40)")
    v.add_argument("--seed", type=number(0, 2**63 - 1, integer=True), default=1)
    v.add_argument("--target", default="host", choices=("host", "arm"))
    v.add_argument("--sanitize", default="none", choices=("none", "undefined", "address"),
                   help="build the C with sanitizers (address needs LD_PRELOAD of libasan)")
    v.add_argument("--numeric", choices=NUMERICS, default=None,
                   help="override the profile's numeric variant (f32: float32 twin vs C, bit for bit)")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=cmd_verify)

    w = sub.add_parser("vehicle", help="run the whole firmware (host build) against the plant, MAVLink on a serial port",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _common(w)
    w.add_argument("--port", help="serial device or pyserial URL (socket://host:port)")
    w.add_argument("--pty", action="store_true", help="create a pty pair and print the name to connect to")
    w.add_argument("--baud", type=number(50, 4_000_000, integer=True), default=None, help="serial speed (default: the profile's [telemetry] baud, "
                                                             "which the firmware is built for)")
    w.add_argument("--initial-depth", type=DEPTH, default=0.5, help="z(0), m")
    w.add_argument("--setpoint", default="0.5", help="depth in m, or time:depth pairs (vehicle time since boot)")
    w.add_argument("--duration", type=DURATION, default=None, help="s of vehicle time (default: until stopped)")
    w.add_argument("--speed", type=SPEED, default=1.0, help="simulated seconds per wall-clock second")
    w.add_argument("--out", help="CSV of the simulation (true and measured depth per control period)")
    w.add_argument("--board", choices=("host", "elf"), default="host",
                   help="host: the host build of the firmware; elf: the flashed image on the virtual STM32F429 (--elf)")
    w.add_argument("--elf", default=None, help="firmware image for --board elf (default: build/firmware/abc-depth.elf)")
    w.add_argument("--key", metavar="FILE", help="MAVLink signing key (abcdepth keygen), built into the host build "
                                                "as make firmware SIGNING_KEY=FILE does")
    w.add_argument("--param-file", metavar="FILE", help="the parameter flash as a file: parameters set by a ground "
                   "station are kept there across runs (created when missing; default: an erased flash, forgotten)")
    w.add_argument("--fault", action="append", metavar="SPEC",
                   help="inject a sensor fault (host build; repeatable; T from the vehicle's boot): the forms of "
                        "abcdepth sim --fault (host/faults.py)")
    w.set_defaults(func=cmd_vehicle)
    from host.sweep.cli import add_sweep_parser

    add_sweep_parser(sub, cmd_sweep)
    from host.vboard.cli import add_board_parser

    add_board_parser(sub)
    from host.pil.serial_cli import add_pil_parser

    add_pil_parser(sub)
    from host.telemetry.cli import add_keygen_parser, add_log_parser, add_plot_parser

    add_log_parser(sub)
    add_plot_parser(sub)
    add_keygen_parser(sub)
    from host.calibrate.cli import add_calibrate_parser

    add_calibrate_parser(sub)
    from host.tune.cli import add_tune_parser

    add_tune_parser(sub)
    return ap


def check_elf(path: str) -> None:
    """--elf: a file pyelftools reads through (sections, their data, segments, symbols), or one line.

    A file that is not an ELF, or an ELF header followed by garbage, would otherwise end in a pyelftools
    traceback somewhere inside the virtual board's loader."""
    from codegen.errors import require_extra

    require_extra("pil", "elftools", what="--elf")
    from elftools.elf.elffile import ELFFile
    from elftools.elf.sections import SymbolTableSection

    p = Path(path)
    if not p.is_file():
        return   # the loader's own message (no firmware image; run make firmware)
    try:
        with open(p, "rb") as f:
            elf = ELFFile(f)
            for sec in elf.iter_sections():
                if sec["sh_type"] != "SHT_NOBITS":
                    sec.data()
                if isinstance(sec, SymbolTableSection):
                    for _ in sec.iter_symbols():
                        pass
            for seg in elf.iter_segments():
                seg.data()
    except Exception as exc:   # ELFError, ELFParseError, struct.error, ...: all mean "not a readable image"
        raise ProfileError(f"--elf {path}: not a readable ELF image ({type(exc).__name__}: {exc})") from None


def _uses_elf(a) -> bool:
    return bool(getattr(a, "elf", None)) and (getattr(a, "func", None).__name__ == "cmd_board" or
                                              getattr(a, "controller", None) == "elf" or
                                              getattr(a, "board", None) == "elf")


def _run_json(a) -> int:
    """--json: stdout holds the command's one JSON document (on failure that, or nothing); every other
    line the command writes to stdout goes to stderr, so that `abcdepth ... --json | jq` always parses."""
    import io
    import json
    from contextlib import redirect_stdout

    buf = io.StringIO()
    try:
        with redirect_stdout(buf):
            rc = run_command(a)
    finally:
        text = buf.getvalue()
        doc, rest, pos = None, [], 0
        dec = json.JSONDecoder()
        while pos < len(text):
            nl = text.find("\n", pos)
            end = len(text) if nl < 0 else nl + 1
            if doc is None and text[pos:end].lstrip()[:1] in ("{", "["):
                try:
                    obj, stop = dec.raw_decode(text, pos + len(text[pos:end]) - len(text[pos:end].lstrip()))
                    doc = text[pos:stop]
                    nl = text.find("\n", stop)
                    end = len(text) if nl < 0 else nl + 1
                    if text[stop:end].strip():
                        rest.append(text[stop:end])
                    pos = end
                    continue
                except ValueError:
                    pass
            rest.append(text[pos:end])
            pos = end
        for line in rest:
            sys.stderr.write(line if line.endswith("\n") else line + "\n")
        if doc is not None:
            sys.stdout.write(doc + "\n")
        sys.stdout.flush()
    return rc


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    if _uses_elf(a):
        try:
            check_elf(a.elf)
        except ValueError as exc:
            print(f"abcdepth: error: {exc}", file=sys.stderr)
            return 2
    if getattr(a, "json", False):
        return _run_json(a)
    return run_command(a)     # ProfileError is a ValueError: one line, exit 2


if __name__ == "__main__":
    sys.exit(main())
