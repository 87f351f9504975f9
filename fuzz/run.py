"""Build and run the uplink fuzzer (fuzz/fuzz_uplink.c), unsigned and signed: `make fuzz SECONDS=N`.

    python fuzz/run.py --seconds 60 [--variant unsigned|signed|both] [--jobs 1]
    python fuzz/run.py --replay FILE...        # the standalone build (gcc or clang, ASan + UBSan), no libFuzzer
    python fuzz/run.py --coverage-only         # the line coverage of the corpus (llvm-cov) of the five uplink files

After a run it prints the line coverage of gcs.c, param_proto.c, params.c, param_store.c and telemetry.c by the
working corpus, the seeds and the regression inputs (clang's source-based coverage, llvm-cov).

Everything goes to build/fuzz/<variant>/: the sources the build needs (the default profile's generated
controller, the MAVLink C library from pymavlink's mavgen, the MS5837 constants, with signing a test key that
is not any vehicle's), the binary, the seed corpus (real frames packed by pymavlink, signed with the test key
for the signed build), the working corpus and any crash (crash-*). A crash found is kept: copy it into
fuzz/regressions/<variant>/, where tests/fuzz/test_fuzz.py replays it with every normal test run.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from codegen.generate import render, write  # noqa: E402
from codegen.profile import load_profile  # noqa: E402
from codegen.resources import firmware_dir  # noqa: E402
from codegen.calibration import COMMAND as CAL_COMMAND  # noqa: E402
from codegen.telemetry import generate_mavlink  # noqa: E402
from host.cbuild import BASE_FLAGS  # noqa: E402
from host.firmware_sim import APP_SOURCES  # noqa: E402

FUZZ = ROOT / "fuzz"
BUILD = ROOT / "build" / "fuzz"
VARIANTS = ("unsigned", "signed")
# a test key for the signed build (derived from a label: not secret, not any vehicle's)
TEST_KEY = hashlib.sha256(b"abc-depth fuzz test key (not a vehicle's)").digest()
FUZZ_FLAGS = ["-g", "-O1", "-fno-omit-frame-pointer", "-Wno-sign-conversion", "-fsanitize=fuzzer,address,undefined",
              "-fno-sanitize-recover=undefined"]
# boot once, copy the state back per input (fuzz_uplink.c FUZZ_SNAPSHOT; clang's section pragma)
SNAPSHOT_FLAGS = ["-DFUZZ_SNAPSHOT", "-include", str(FUZZ / "snapshot_section.h")]
STANDALONE_FLAGS = ["-g", "-O1", "-fno-omit-frame-pointer", "-Wno-sign-conversion", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=undefined", "-DFUZZ_STANDALONE"]


def sensor_header(profile) -> str:
    """The MS5837 the harness plays: the model's default PROM, and the raw values of 0.5 m at 15 degC."""
    from host.ms5837_model import ADDR, PRODUCT, PROM_02BA, PROM_30BA, make_prom, raw_for

    model = profile.sensor["model"]
    c = PROM_30BA if model == "30BA" else PROM_02BA
    prom = make_prom(c, PRODUCT[model])
    prom += [0] * (8 - len(prom))
    p = profile.sensor["surface_pressure_pa"] + profile.sensor["fluid_density_kg_m3"] * 9.80665 * 0.5
    d1, d2 = raw_for(model, c, p, 1500)
    return ("/* fuzz_sensor.h - written by fuzz/run.py (host/ms5837_model.py): the MS5837 of the fuzz harness */\n"
            f"#define FUZZ_MS5837_ADDR 0x{ADDR:02x}u\n"
            f"#define FUZZ_PROM {{{', '.join(f'0x{w:04x}u' for w in prom)}}}\n"
            f"#define FUZZ_D1 {d1}u\n#define FUZZ_D2 {d2}u\n")


def prepare(variant: str) -> Path:
    """The build directory of `variant` with every generated source the harness needs."""
    out = BUILD / variant
    gen = out / "generated"
    prof = load_profile()
    write(render(prof), gen)
    (gen / "fuzz_sensor.h").write_text(sensor_header(prof))
    if variant == "signed":
        from host.telemetry.signing import c_header

        fd = os.open(gen / "abc_signing_key.h", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(c_header(TEST_KEY))
    generate_mavlink(out / "mavlink")
    return out


def compile_harness(variant: str, cc: str, flags: list[str], exe: Path) -> Path:
    out = prepare(variant)
    fw = firmware_dir()
    cmd = [cc, *[f for f in BASE_FLAGS if f not in ("-O2",)], *flags,
           *(["-DABC_SIGNING"] if variant == "signed" else []),
           "-I", str(out / "generated"), "-I", str(fw / "app"), "-I", str(fw / "hal"), "-I", str(fw / "host"),
           "-isystem", str(out / "mavlink"),
           str(out / "generated" / "abc_controller.c"), *[str(fw / s) for s in APP_SOURCES], str(FUZZ / "fuzz_uplink.c"),
           "-lm", "-o", str(exe)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"fuzz: building {exe.name} failed:\n{r.stderr[-4000:]}")
    return exe


def build(variant: str) -> Path:
    if shutil.which("clang") is None:
        raise SystemExit("fuzz: clang not found (Debian: apt-get install clang)")
    return compile_harness(variant, "clang", FUZZ_FLAGS + SNAPSHOT_FLAGS, BUILD / variant / "fuzz_uplink")


def build_standalone(variant: str, snapshot: bool = False) -> Path:
    """The replay build: a fresh boot per input; with `snapshot` (clang) the libFuzzer build's boot-once state copy,
    so that a test can show the two give the same runs."""
    if snapshot:
        return compile_harness(variant, "clang", STANDALONE_FLAGS + SNAPSHOT_FLAGS, BUILD / variant / "replay_snapshot")
    cc = os.environ.get("CC") or ("gcc" if shutil.which("gcc") else "clang")
    return compile_harness(variant, cc, STANDALONE_FLAGS, BUILD / variant / "replay_uplink")


def seed_frames(variant: str) -> dict[str, bytes]:
    """Real frames, packed by pymavlink as a ground station (system 255) sends them; signed with the test key
    for the signed build (mavutil's setup_signing, the wall clock's timestamp)."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as m2

    class Gcs:
        def __init__(self, sysid=255, compid=190):
            self.mav = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            if variant == "signed":
                mavutil.mavfile.setup_signing(self, TEST_KEY, sign_outgoing=True)

        def pack(self, *msgs):
            out = b""
            for msg in msgs:
                out += msg.pack(self.mav)
                self.mav.seq = (self.mav.seq + 1) % 256
            return out

    def cmd(c, *p, target=1, conf=0):
        p = list(p) + [0.0] * (7 - len(p))
        return m2.MAVLink_command_long_message(target, 1, c, conf, *p)

    hb = m2.MAVLink_heartbeat_message(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    arm = cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    disarm = cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    sp = m2.MAVLink_set_position_target_local_ned_message(1000, 1, 1, m2.MAV_FRAME_LOCAL_NED, 0b0000110111111011,
                                                         0, 0, 0.8, 0, 0, 0, 0, 0, 0, 0, 0)
    g = Gcs()
    seeds = {
        "heartbeat": g.pack(hb),
        "arm": g.pack(hb, arm),
        "arm_disarm_retry": g.pack(arm, disarm, cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, conf=1)),
        "arm_int": g.pack(m2.MAVLink_command_int_message(1, 1, 0, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1.0,
                                                         0, 0, 0, 0, 0, 0)),
        "setpoint": g.pack(arm, sp),
        "set_mode": g.pack(m2.MAVLink_set_mode_message(1, 1, 19), cmd(m2.MAV_CMD_DO_SET_MODE, 1, 2)),
        "calibration": g.pack(arm, cmd(CAL_COMMAND, 1.0)),
        "param_list": g.pack(m2.MAVLink_param_request_list_message(1, 1)),
        "param_read": g.pack(m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1),
                             m2.MAVLink_param_request_read_message(1, 1, b"", 3)),
        "param_set": g.pack(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.003, 9),
                            m2.MAVLink_param_set_message(1, 1, b"SP_MAX_M", 0.8, 9),
                            m2.MAVLink_param_set_message(1, 1, b"ABC_LAMBDA", 0.9, 9)),
        "param_set_sysid": g.pack(m2.MAVLink_param_set_message(1, 1, b"SYSID_MYGCS", 254.0, 9)) +
                           Gcs(sysid=254).pack(hb, arm),
        "requests": g.pack(cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                           cmd(m2.MAV_CMD_REQUEST_MESSAGE, 300), cmd(m2.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1),
                           m2.MAVLink_mission_request_list_message(1, 1, 0),
                           m2.MAVLink_ping_message(1, 2, 0, 0), m2.MAVLink_timesync_message(0, 5)),
        "ftp": g.pack(m2.MAVLink_file_transfer_protocol_message(0, 1, 1, bytes([1, 0, 0, 3, 0, 0, 0]) + bytes(244))),
        # the handlers' other branches (each a real frame a ground station may send)
        "requests_more": g.pack(cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_HEARTBEAT),
                                cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_SYS_STATUS),
                                cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_VFR_HUD),
                                cmd(m2.MAV_CMD_REQUEST_MESSAGE, 9999),
                                cmd(m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0),
                                cmd(m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0.0), cmd(31999)),
        "broadcast": g.pack(cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=0),
                            m2.MAVLink_set_position_target_local_ned_message(7, 0, 0, m2.MAV_FRAME_LOCAL_NED,
                                                                             0b0000110111111011, 0, 0, 0.7, 0, 0, 0,
                                                                             0, 0, 0, 0, 0),
                            m2.MAVLink_param_set_message(0, 0, b"GATE_NOISE_M", 0.004, 9),
                            m2.MAVLink_param_request_list_message(0, 0)),
        "modes": g.pack(arm, cmd(m2.MAV_CMD_DO_SET_MODE, 1, 9), cmd(m2.MAV_CMD_DO_SET_MODE, 1, 3),
                        cmd(m2.MAV_CMD_DO_SET_MODE, 0, 2), m2.MAVLink_set_mode_message(1, 1, 9),
                        m2.MAVLink_set_mode_message(1, 0, 2)),
        "setpoint_retry": g.pack(arm, sp, sp, m2.MAVLink_set_position_target_local_ned_message(
            1001, 1, 1, m2.MAV_FRAME_LOCAL_NED, 0b0000110111111011, 0, 0, 99.0, 0, 0, 0, 0, 0, 0, 0, 0)),
        "calibration_abort": g.pack(arm, cmd(CAL_COMMAND, 1.0), hb, cmd(CAL_COMMAND, 0.0), cmd(CAL_COMMAND, 7.0)),
        "param_types": g.pack(m2.MAVLink_param_set_message(1, 1, b"ARMING_S", 3.0, m2.MAV_PARAM_TYPE_INT32),
                              m2.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9),
                              m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.004, 9),
                              m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.005, 9),
                              m2.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1),
                              m2.MAVLink_param_request_read_message(1, 1, b"", 500)),
    }
    v1 = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    seeds["mavlink1"] = arm.pack(v1, force_mavlink1=True)
    return seeds


def write_seeds(variant: str) -> Path:
    d = BUILD / variant / "seeds"
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for name, raw in seed_frames(variant).items():
        (d / name).write_bytes(raw)
    return d


def run(variant: str, seconds: int, jobs: int = 1) -> dict:
    exe = build(variant)
    seeds = write_seeds(variant)
    corpus = BUILD / variant / "corpus"
    corpus.mkdir(exist_ok=True)
    art = BUILD / variant / "artifacts"
    art.mkdir(exist_ok=True)
    cmd = [str(exe), str(corpus), str(seeds), f"-dict={FUZZ / 'mavlink.dict'}", f"-max_total_time={seconds}",
           "-print_final_stats=1", f"-artifact_prefix={art}/", "-max_len=2048", "-timeout=20", "-rss_limit_mb=2048"]
    if jobs > 1:
        cmd += [f"-fork={jobs}"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    log = r.stderr
    (BUILD / variant / "last_run.log").write_text(log)
    execs = re.findall(r"stat::number_of_executed_units:\s*(\d+)", log)
    crashes = sorted(p.name for p in art.iterdir() if p.name.startswith(("crash-", "leak-", "timeout-", "oom-")))
    return {"variant": variant, "returncode": r.returncode, "execs": int(execs[-1]) if execs else None,
            "seconds": seconds, "crashes": crashes, "log": str(BUILD / variant / "last_run.log"),
            "tail": "\n".join(log.strip().splitlines()[-25:])}


COVERED = ("gcs.c", "param_proto.c", "params.c", "param_store.c", "telemetry.c")


def coverage(variant: str) -> dict[str, tuple[int, int]]:
    """Line coverage of COVERED by the working corpus, the seeds and the regression inputs: the replay build with
    clang's source-based coverage (-fprofile-instr-generate -fcoverage-mapping; no sanitizers, a fresh boot per
    input), llvm-profdata and llvm-cov. {file: (lines covered, lines)}."""
    for tool in ("llvm-profdata", "llvm-cov"):
        if shutil.which(tool) is None:
            raise SystemExit(f"fuzz: {tool} not found (Debian: apt-get install llvm)")
    exe = compile_harness(variant, "clang", ["-g", "-O0", "-Wno-sign-conversion", "-DFUZZ_STANDALONE",
                                             "-fprofile-instr-generate", "-fcoverage-mapping"],
                          BUILD / variant / "replay_coverage")
    inputs = [f for d in (BUILD / variant / "corpus", write_seeds(variant), FUZZ / "regressions" / variant)
              if d.is_dir() for f in sorted(d.iterdir()) if f.is_file()]
    raw, prof = BUILD / variant / "coverage.profraw", BUILD / variant / "coverage.profdata"
    for k in range(0, len(inputs), 200):           # the command line in pieces
        part = BUILD / variant / f"coverage-{k}.profraw"
        r = subprocess.run([str(exe), *map(str, inputs[k:k + 200])], capture_output=True, text=True,
                           env={**os.environ, "LLVM_PROFILE_FILE": str(part)})
        if r.returncode != 0:
            raise SystemExit(f"fuzz: the coverage replay failed:\n{r.stderr[-2000:]}")
    parts = sorted((BUILD / variant).glob("coverage-*.profraw"))
    subprocess.run(["llvm-profdata", "merge", "-sparse", *map(str, parts), "-o", str(prof)], check=True)
    for q in parts:
        q.unlink()
    raw.unlink(missing_ok=True)
    app = firmware_dir() / "app"
    r = subprocess.run(["llvm-cov", "report", str(exe), f"-instr-profile={prof}", *[str(app / f) for f in COVERED]],
                       capture_output=True, text=True, check=True)
    out = {}
    for line in r.stdout.splitlines():
        f = line.split()
        if f and Path(f[0]).name in COVERED:
            # Filename Regions Missed Cover Functions Missed Executed Lines Missed Cover ...
            lines, missed = int(f[7]), int(f[8])
            out[Path(f[0]).name] = (lines - missed, lines)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--variant", choices=VARIANTS + ("both",), default="both")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--replay", nargs="*", default=None, help="replay these inputs on the standalone build")
    ap.add_argument("--coverage-only", action="store_true", help="only the line coverage of the corpus as it is")
    a = ap.parse_args(argv)
    variants = VARIANTS if a.variant == "both" else (a.variant,)
    if a.replay is not None:
        rc = 0
        for v in variants:
            exe = build_standalone(v)
            rc |= subprocess.run([str(exe), *a.replay]).returncode
        return rc
    bad = 0
    for v in variants:
        if not a.coverage_only:
            res = run(v, a.seconds, a.jobs)
            print(f"fuzz {v}: {res['execs']} executions in {a.seconds} s, exit {res['returncode']}, "
                  f"crashes: {', '.join(res['crashes']) or 'none'} (log: {res['log']})")
            if res["returncode"] != 0 or res["crashes"]:
                print(res["tail"], file=sys.stderr)
                bad = 1
        cov = coverage(v)
        print(f"fuzz {v}: line coverage of the corpus: " +
              ", ".join(f"{f} {c}/{n} ({100 * c / n:.1f} %)" for f, (c, n) in cov.items()))
    return bad


if __name__ == "__main__":
    sys.exit(main())
