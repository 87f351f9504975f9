"""`abcdepth calibrate`: the procedure on the simulated vehicle (--plant), or the fit of a log (--from-log)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from codegen.profile import ProfileError, load_profile
from host.cli_args import check_output, dumps, number


def add_calibrate_parser(sub) -> None:
    c = sub.add_parser("calibrate", help="measure the thruster and the vehicle: dead-zone, slopes, buoyancy, damping, lag",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    src = c.add_argument_group("source (one of)")
    src.add_argument("--plant", default=None, help="simulate the procedure on this plant file (path or bundled name); "
                                                   "with --from-log: the vehicle's mass and the sensor")
    src.add_argument("--from-log", default=None, help="fit a recorded run: CSV with columns time_s, depth_m, pwm_us, "
                                                      "or a .tlog of the firmware's calibration (its CALREC frames)")
    src.add_argument("--port", default=None, metavar="URL",
                     help="run the firmware's procedure on a vehicle: serial device, a pty of abcdepth vehicle --pty, "
                          "socket://host:port (with --plant: the vehicle's mass)")
    live = c.add_argument_group("with --port")
    live.add_argument("--baud", type=number(1, 10_000_000, integer=True), default=None,
                      help="serial speed (default: the profile's [telemetry] baud)")
    live.add_argument("--key", default=None, metavar="FILE",
                      help="MAVLink signing key (abcdepth keygen): sign the uplink, check the downlink")
    live.add_argument("--speed", type=number(0.01, 1000.0), default=1.0,
                      help="the vehicle runs this many times faster than real time (a simulated one: abcdepth "
                           "vehicle --speed); heartbeats and waits scale with it")
    c.add_argument("--profile", default="paper", help="controller profile: band, envelope ([calibration]), depth hold")
    c.add_argument("--out", required=True, help="output directory (plant.toml, profile.toml, report.md, record.csv)")
    c.add_argument("--seed", type=number(0, 2**63 - 1, integer=True), default=None,
                   help="the simulated plant's noise seed (default: the plant file's)")
    c.add_argument("--json", action="store_true", help="the fit as JSON on stdout")
    t = c.add_argument_group("tuning (--tune: abcdepth tune on the fit, into OUT/tune/)")
    t.add_argument("--tune", action="store_true", help="then tune the profile's law on the fit's distribution, verify "
                                                       "it against the default gains and write OUT/tune/")
    from host.tune.cli import add_tune_args

    add_tune_args(t, standalone=False)
    c.set_defaults(func=cmd_calibrate)


def _with_abort_signals(fn):
    """Run fn with Ctrl-C (SIGINT) and SIGTERM both raising KeyboardInterrupt, which run_live turns into
    the abort command; SIGINT explicitly, since a process started in the background inherits it
    ignored and Python leaves it so."""
    import signal

    def _raise(signum, frame):
        raise KeyboardInterrupt

    try:
        old = {sig: signal.signal(sig, h) for sig, h in ((signal.SIGINT, signal.default_int_handler),
                                                        (signal.SIGTERM, _raise))}
    except ValueError:          # not the main thread
        return fn()
    try:
        return fn()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def cmd_calibrate(a) -> int:
    from .api import CalibrationAbort, calibrate_log, calibrate_plant, calibrate_record, load_base_plant
    from .report import write_outputs

    if a.port is not None and a.from_log is not None:
        raise ProfileError("--port and --from-log: give one source (a live run or a recorded one)")
    if a.port is None:
        for flag, given in (("--baud", a.baud is not None), ("--key", a.key is not None), ("--speed", a.speed != 1.0)):
            if given:
                raise ProfileError(f"{flag} is for a live run (--port URL)")
    if a.from_log is None and a.plant is None and a.port is None:
        raise ProfileError("give --plant FILE (simulate the procedure), --from-log CSV (fit a recorded run) or "
                           "--port URL (run it on a vehicle)")
    if not a.tune:
        for flag, given in (("--controller", a.controller is not None), ("--grid", a.grid is not None)):
            if given:
                raise ProfileError(f"{flag} is for the tuning: add --tune")
    check_output(a.out, "--out", is_dir=True)
    prof = load_profile(a.profile)
    if a.port is not None:
        if a.seed is not None:
            raise ProfileError("--seed is for a simulated run (--plant without --port)")
        from host.telemetry.signing import read_key

        from .live import run_live

        key = read_key(Path(a.key)) if a.key is not None else None
        base = load_base_plant(a.plant or "paper_vehicle")
        live = _with_abort_signals(lambda: run_live(prof, a.port, baud=a.baud, key=key, speed=a.speed,
                                                    progress=sys.stderr))
        out = Path(a.out)
        if not live.complete:
            out.mkdir(parents=True, exist_ok=True)
            live.record.write_csv(out / "record.csv")
            raise CalibrationAbort(f"calibration aborted by the vehicle: {live.reason}; nothing fitted, the record "
                                   f"so far ({live.record.duration_s:.0f} s) is in {out / 'record.csv'}")
        if a.plant is None:
            print("calibrate: mass and sensor from the bundled paper_vehicle plant (give --plant for yours)",
                  file=sys.stderr)
        res = calibrate_record(live.record, prof, base, f"the plant file {base.name}: mass_kg + added_mass_kg")
        res.recoveries = live.recoveries
        source = f"live run on {a.port}" + (f" ({live.lost} record samples lost on the link, filled)" if live.lost else "")
    elif a.from_log is not None:
        if a.seed is not None:
            raise ProfileError("--seed is for a simulated run (--plant without --from-log)")
        base = load_base_plant(a.plant or "paper_vehicle")
        res = calibrate_log(a.from_log, prof, base)
        if a.plant is None:       # after the fit: a refusal stays one line
            print("calibrate: mass and sensor from the bundled paper_vehicle plant (give --plant for yours)",
                  file=sys.stderr)
        source = f"log {Path(a.from_log).name}"
    else:
        plant = load_base_plant(a.plant)
        res = calibrate_plant(prof, plant, seed=a.seed, progress=sys.stderr)
        source = f"simulated run on {plant.name}" + (f" (seed {a.seed})" if a.seed is not None else "")
    tuned = _tune(a, prof, res) if a.tune else None     # before anything is written: a refusal writes nothing
    paths = write_outputs(Path(a.out), res, source)
    if tuned is not None:
        from host.tune.cli import summary_line, write_outputs as write_tune

        summary_line(tuned, write_tune(Path(a.out) / "tune", tuned, f"the fit of {source}"))
    f = res.fit
    ci = f.ci
    print(f"calibrate: dead-zone [{f.u_l:.1f}, {f.u_r:.1f}] µs (95 %: [{ci['u_l'][0]:.1f}, {ci['u_l'][1]:.1f}], "
          f"[{ci['u_r'][0]:.1f}, {ci['u_r'][1]:.1f}]), slopes [{f.g_l:.4f}, {f.g_r:.4f}] N/µs (95 %: "
          f"[{ci['g_l'][0]:.4f}, {ci['g_l'][1]:.4f}], [{ci['g_r'][0]:.4f}, {ci['g_r'][1]:.4f}]), B {f.B:.3f} N, "
          f"damping {f.d_l:.2f} N s/m + {f.d_q:.1f} N s²/m², tau {f.tau:.3f} s"
          f"{'' if f.tau_identified else ' (kept)'}; {f.duration_s:.0f} s; report: {paths['report']}", file=sys.stderr)
    if a.json:
        d = f.as_json()
        d["stopping_distance_m"] = res.stopping_m
        if tuned is not None:
            from host.tune.cli import outcome_json

            d["tune"] = outcome_json(tuned)
        print(dumps(d))
    return 0


def _tune(a, prof, res):
    """`abcdepth tune` on this fit: the fitted plant, its distribution, the --profile's law (or --controller)."""
    import os

    from host.plant import plant_from_dict
    from host.sweep.dist import Distribution
    from host.tune.cli import run_tune

    plant = plant_from_dict(res.plant_dict, src="the fitted plant")
    dist = Distribution(res.dist_dict, "the fit's distribution (plant_dist.toml)")
    workers = a.workers if a.workers is not None else (os.cpu_count() or 1)
    return run_tune(plant, dist, "the fit's distribution (plant_dist.toml)", a.controller, prof, a.grid, a.budget,
                    a.tune_n, a.tune_seed, a.verify_n, workers, progress=sys.stderr, min_gain=a.min_gain)
