"""The closed uplink (docs/telemetry.md, "Uplink policy" and "Signing"): the firmware's host build
against pymavlink's own signing as the peer; the key file and its header; the library's SHA-256
against hashlib; retries applied once.

Every refusal is checked three ways: the vehicle's counter for its reason went up by one, the
command had no effect, and no COMMAND_ACK came back."""
import hashlib
import os
import random
import stat
import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2

from codegen.profile import ProfileError, load_profile
from host.firmware_sim import FirmwareSim
from host.plant import load_plant
from host.telemetry import signing
from host.telemetry.errors import TelemetryError

KEY = bytes(random.Random(1305).randrange(256) for _ in range(32))
OTHER_KEY = bytes(random.Random(99).randrange(256) for _ in range(32))
MASK = 0b0000110111111011


class Peer:
    """A ground station: pymavlink's MAVLink object, its signing set up by mavutil's own setup_signing."""

    def __init__(self, key=None, sysid=255, compid=190, link_id=0, initial_timestamp=None):
        self.mav = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            mavutil.mavfile.setup_signing(self, key, sign_outgoing=True, link_id=link_id,
                                          initial_timestamp=initial_timestamp)

    def pack(self, msg, v1=False) -> bytes:
        raw = msg.pack(self.mav, force_mavlink1=v1)
        self.mav.seq = (self.mav.seq + 1) % 256
        return raw


def drain(fw):
    buf = fw.ffi.new("uint8_t[]", 4096)
    out = b""
    while True:
        n = fw.lib.host_uart_take(buf, 4096)
        if not n:
            return out
        out += bytes(fw.ffi.buffer(buf, n))


def decode_all(data, key=None):
    """Every frame in data, decoded by pymavlink; with key, pymavlink checks every signature."""
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.timestamp = 0
    msgs = mav.parse_buffer(data) or []
    return mav, msgs


def count(fw, name):
    return fw.lib.telem_count(getattr(fw.lib, "TELEM_COUNT_" + name))


def refusals(fw):
    return {n: count(fw, n) for n in ("RX_NOT_GCS", "RX_MAVLINK1", "RX_UNSIGNED", "RX_BAD_SIGNATURE", "RX_REPLAYED",
                                      "RX_STALE", "RX_SIGNED_NO_KEY", "RX_DUPLICATES", "CMDS_APPLIED")}


def give(fw, raw: bytes, key=None):
    """Feed uplink bytes, run 30 ms; return the COMMAND_ACKs sent (signature-checked with key)."""
    fw.lib.host_uart_give(raw, len(raw))
    fw.run_until(fw.t_us + 30_000)
    mav, msgs = decode_all(drain(fw), key)
    if key is not None:
        assert mav.signing.badsig_count == 0
    return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def setpoint(z, t_ms=0, target=1):
    return m2.MAVLink_set_position_target_local_ned_message(t_ms, target, 1, m2.MAV_FRAME_LOCAL_NED, MASK,
                                                             0, 0, z, 0, 0, 0, 0, 0, 0, 0, 0)


def arm(on, confirmation=0, target=1):
    return m2.MAVLink_command_long_message(target, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, confirmation,
                                           1.0 if on else 0.0, 0, 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def signed_fw_build():
    FirmwareSim(load_profile(), load_plant(), z0=0.5, key=KEY)   # build once for the module


def new_fw(key=KEY, profile=None):
    fw = FirmwareSim(profile or load_profile(), load_plant(), z0=0.5, key=key)
    fw.run_until(3_000_000)
    drain(fw)
    return fw


# ---------------------------------------------------------------------------------------------- firmware


def test_signed_commands_accepted_and_every_downlink_frame_signed_for_pymavlink(signed_fw_build):
    fw = new_fw()
    assert count(fw, "SIGNING") == 1
    gcs = Peer(KEY)
    ack = give(fw, gcs.pack(setpoint(0.9, t_ms=10)), key=KEY)
    assert [(a.command, a.result, a.target_system) for a in ack] == [(84, m2.MAV_RESULT_ACCEPTED, 255)]
    assert fw.get("SETPOINT_UM") == 900_000
    assert give(fw, gcs.pack(arm(False)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED and fw.telem("ARMED") == 0
    fw.run_until(fw.t_us + 5_000_000)
    data = drain(fw)
    mav, msgs = decode_all(data, KEY)                 # pymavlink checks every signature and timestamp
    # 5 s: 5 x (HEARTBEAT, SYS_STATUS, VFR_HUD) and the state at the signed budget's telemetry rate
    assert len(msgs) >= 17 and all(m.get_type() != "BAD_DATA" for m in msgs)
    assert mav.signing.goodsig_count == len(msgs) and mav.signing.badsig_count == 0
    assert {"HEARTBEAT", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "DEBUG_FLOAT_ARRAY"} <= {m.get_type() for m in msgs}
    # the vehicle's clock took the ground station's timestamp and runs on from it (10 µs units)
    stamps = [signing.frame_timestamp(m.get_msgbuf())[1] for m in msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert stamps[0] > gcs.mav.signing.timestamp - 1
    sp = [(m.time_usec // 1000, signing.frame_timestamp(m.get_msgbuf())[1]) for m in msgs
          if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    (ms0, ts0), (ms1, ts1) = sp[0], sp[-1]
    assert ms1 - ms0 >= 2000
    assert abs((ts1 - ts0) - (ms1 - ms0) * 100) <= len(msgs) + 100   # + 1 per frame signed, +- 1 ms
    assert refusals(fw) == dict.fromkeys(refusals(fw), 0) | {"CMDS_APPLIED": 2}


def test_unsigned_wrong_key_replayed_stale_v1_and_foreign_commands_refused_and_counted(signed_fw_build):
    fw = new_fw()
    gcs = Peer(KEY)
    assert give(fw, gcs.pack(setpoint(0.8, t_ms=1)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    base = refusals(fw)

    def refused(raw, reason):
        before = refusals(fw)
        assert give(fw, raw, key=KEY) == []
        after = refusals(fw)
        assert after[reason] == before[reason] + 1, reason
        assert {k: after[k] - before[k] for k in after if k != reason} == dict.fromkeys(set(after) - {reason}, 0)
        assert fw.get("SETPOINT_UM") == 800_000

    refused(Peer().pack(setpoint(1.5, t_ms=2)), "RX_UNSIGNED")
    refused(Peer(OTHER_KEY).pack(setpoint(1.5, t_ms=3)), "RX_BAD_SIGNATURE")
    good = gcs.pack(setpoint(1.2, t_ms=4))
    assert give(fw, good, key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED and fw.get("SETPOINT_UM") == 1_200_000
    assert give(fw, gcs.pack(setpoint(0.8, t_ms=5)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    refused(good, "RX_REPLAYED")                                   # the same bytes again
    old = Peer(KEY, initial_timestamp=gcs.mav.signing.timestamp - 6_000_000)    # 60 s behind
    refused(old.pack(setpoint(1.5, t_ms=6)), "RX_REPLAYED")       # same stream (255, 190, link 0)
    stale = Peer(KEY, link_id=3, initial_timestamp=gcs.mav.signing.timestamp - 12_000_000)  # new stream, 2 min old
    refused(stale.pack(setpoint(1.5, t_ms=7)), "RX_STALE")
    refused(Peer(KEY).pack(setpoint(1.5, t_ms=8), v1=True), "RX_MAVLINK1")
    refused(Peer(KEY, sysid=7).pack(setpoint(1.5, t_ms=9)), "RX_NOT_GCS")
    refused(Peer(KEY, sysid=1, compid=1).pack(setpoint(1.5, t_ms=10)), "RX_NOT_GCS")   # spoofing the vehicle
    # a cut signature (CRC good, signature bytes damaged) is a bad signature, not a command
    raw = bytearray(gcs.pack(setpoint(1.5, t_ms=11)))
    raw[-1] ^= 0x10
    refused(bytes(raw), "RX_BAD_SIGNATURE")
    # and the real ground station still gets through afterwards, arm and disarm alike
    assert give(fw, gcs.pack(arm(False)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED and fw.telem("ARMED") == 0
    assert give(fw, gcs.pack(arm(True)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED and fw.telem("ARMED") == 1
    assert refusals(fw)["CMDS_APPLIED"] == base["CMDS_APPLIED"] + 4


def test_arm_disarm_refused_the_same_way(signed_fw_build):
    fw = new_fw()
    assert fw.telem("ARMED") == 1
    for raw in (Peer().pack(arm(False)), Peer(OTHER_KEY).pack(arm(False)), Peer(KEY).pack(arm(False), v1=True),
                Peer(KEY, sysid=1, compid=1).pack(arm(False))):
        assert give(fw, raw, key=KEY) == [] and fw.telem("ARMED") == 1
    r = refusals(fw)
    assert (r["RX_UNSIGNED"], r["RX_BAD_SIGNATURE"], r["RX_MAVLINK1"], r["RX_NOT_GCS"], r["CMDS_APPLIED"]) == (1, 1, 1, 1, 0)


def test_without_a_key_only_mavlink2_from_the_ground_station_and_no_unverifiable_signature():
    fw = new_fw(key=None)
    assert count(fw, "SIGNING") == 0
    assert give(fw, Peer(KEY).pack(setpoint(1.5, t_ms=1))) == []            # signed: cannot be checked here
    assert give(fw, Peer().pack(setpoint(1.5, t_ms=2), v1=True)) == []
    assert give(fw, Peer(sysid=1, compid=1).pack(setpoint(1.5, t_ms=3))) == []
    assert give(fw, Peer(sysid=42).pack(arm(False))) == []
    assert fw.get("SETPOINT_UM") != 1_500_000 and fw.telem("ARMED") == 1
    r = refusals(fw)
    assert (r["RX_SIGNED_NO_KEY"], r["RX_MAVLINK1"], r["RX_NOT_GCS"], r["CMDS_APPLIED"]) == (1, 1, 2, 0)
    ack = give(fw, Peer().pack(setpoint(1.5, t_ms=4)))
    assert ack[0].result == m2.MAV_RESULT_ACCEPTED and fw.get("SETPOINT_UM") == 1_500_000
    _, msgs = decode_all(drain(fw) + b"")
    assert all(not (m.get_header().incompat_flags & 1) for m in msgs)      # the downlink is not signed


def test_gcs_system_ids_from_the_profile():
    prof = load_profile().with_changes(telemetry={"gcs_system_ids": [200, 201]})
    fw = new_fw(key=None, profile=prof)
    assert give(fw, Peer(sysid=255).pack(setpoint(1.1, t_ms=1))) == []
    assert give(fw, Peer(sysid=201).pack(setpoint(1.1, t_ms=2)))[0].result == m2.MAV_RESULT_ACCEPTED
    assert fw.get("SETPOINT_UM") == 1_100_000 and refusals(fw)["RX_NOT_GCS"] == 1
    with pytest.raises(ProfileError, match=r"gcs_system_ids .* own system_id"):
        load_profile().with_changes(telemetry={"gcs_system_ids": [255, 1]})
    with pytest.raises(ProfileError, match=r"\[telemetry\] gcs_system_ids must be a list"):
        load_profile().with_changes(telemetry={"gcs_system_ids": [256]})
    assert load_profile().telemetry["gcs_system_ids"] == [255]        # absent from the bundled profiles: the default


def test_a_retried_command_is_acked_again_but_applied_once(signed_fw_build):
    fw = new_fw()
    gcs = Peer(KEY)
    for conf in (0, 1, 2):                                              # arm, ack lost, resent twice
        ack = give(fw, gcs.pack(arm(False, confirmation=conf)), key=KEY)
        assert [(a.command, a.result) for a in ack] == [(400, m2.MAV_RESULT_ACCEPTED)]
    assert (count(fw, "CMDS_APPLIED"), count(fw, "RX_DUPLICATES")) == (1, 2)
    host_arm = fw.lib.host_set_armed
    host_arm(1)                                                         # armed by another path meanwhile
    assert give(fw, gcs.pack(arm(False, confirmation=3)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    assert fw.telem("ARMED") == 1                                       # a late retry does not act again
    assert give(fw, gcs.pack(arm(False, confirmation=0)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    assert fw.telem("ARMED") == 0 and count(fw, "CMDS_APPLIED") == 2    # confirmation 0: a new command
    # a refused command's retry gets the same refusal, counted once in REFUSED
    refused0 = fw.telem("REFUSED")
    for _ in range(2):
        assert give(fw, gcs.pack(setpoint(9.0, t_ms=77)), key=KEY)[0].result == m2.MAV_RESULT_DENIED
    assert fw.telem("REFUSED") == refused0 + 1 and count(fw, "RX_DUPLICATES") == 4
    # set-points: the same time_boot_ms and z is a resend; another time_boot_ms is a new command
    assert give(fw, gcs.pack(setpoint(0.7, t_ms=80)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    fw.lib.host_set_setpoint(600_000)
    assert give(fw, gcs.pack(setpoint(0.7, t_ms=80)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    assert fw.get("SETPOINT_UM") == 600_000 and count(fw, "RX_DUPLICATES") == 5
    assert give(fw, gcs.pack(setpoint(0.7, t_ms=81)), key=KEY)[0].result == m2.MAV_RESULT_ACCEPTED
    assert fw.get("SETPOINT_UM") == 700_000


def test_a_reboot_restarts_the_sequence_and_the_signing_clock(signed_fw_build):
    fw = new_fw()
    gcs = Peer(KEY)
    give(fw, gcs.pack(setpoint(0.9, t_ms=1)), key=KEY)
    t_before = count(fw, "SIGN_TIMESTAMP_LO") | count(fw, "SIGN_TIMESTAMP_HI") << 32
    assert t_before >= gcs.mav.signing.timestamp - 1
    fw.lib.host_boot(fw.t_us & 0xFFFFFFFF)
    # the clock restarts at the floor stored before (issue 25: above every frame accepted), not at what it was
    floor = count(fw, "SIGN_FLOOR_LO") | count(fw, "SIGN_FLOOR_HI") << 32
    assert t_before < floor and count(fw, "CMDS_APPLIED") == 0
    assert (count(fw, "SIGN_TIMESTAMP_LO") | count(fw, "SIGN_TIMESTAMP_HI") << 32) == floor
    fw.run_until(fw.t_us + 20_000)
    _, msgs = decode_all(drain(fw))
    assert msgs[0].get_type() == "HEARTBEAT" and msgs[0].get_seq() == 0
    assert msgs[0].system_status == m2.MAV_STATE_BOOT
    # the ground station's next signed frame above the floor sets the clock again: the stream's timestamps go on
    gcs.mav.signing.timestamp = max(gcs.mav.signing.timestamp, floor + 1)
    give(fw, gcs.pack(m2.MAVLink_heartbeat_message(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)), key=KEY)
    assert (count(fw, "SIGN_TIMESTAMP_LO") | count(fw, "SIGN_TIMESTAMP_HI") << 32) >= gcs.mav.signing.timestamp - 1


# ------------------------------------------------------------------------------------------- SHA-256


# the library's SHA-256 behind one function (odd-sized updates); its prototype is the cffi declaration
SHA48_C = r"""
#include <stdint.h>
#include <string.h>
#include "mavlink_sha256.h"
void sha48(const uint8_t *p, uint32_t n, uint8_t out[6])
{
    mavlink_sha256_ctx c;
    uint32_t i = 0;
    mavlink_sha256_init(&c);
    while (i < n) {
        uint32_t k = (n - i) > 61u ? 61u : n - i;
        mavlink_sha256_update(&c, p + i, k);
        i += k;
    }
    mavlink_sha256_final_48(&c, out);
}
"""


@pytest.fixture(scope="module")
def sha256_lib():
    from codegen.telemetry import generate_mavlink
    from host.cbuild import build_c, build_root

    mav = generate_mavlink(build_root().parent / "mavlink")
    return build_c("abc_sha256", SHA48_C, flags=["-O1"], include_dirs=[mav])


def test_the_librarys_sha256_against_hashlib_and_the_fips_vectors(sha256_lib):
    ffi, lib = sha256_lib.ffi, sha256_lib.lib

    def sha48(data: bytes) -> bytes:
        out = ffi.new("uint8_t[6]")
        lib.sha48(data, len(data), out)
        return bytes(out)

    vectors = {b"": "e3b0c44298fc", b"abc": "ba7816bf8f01",                            # FIPS 180-4 examples
               b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq": "248d6a61d206",
               b"a" * 1_000_000: "cdc76e5c9914"}
    for msg, digest in vectors.items():
        assert sha48(msg).hex() == digest
    rng = random.Random(180)
    for n in list(range(0, 130)) + [rng.randrange(130, 5000) for _ in range(60)]:   # every padding case
        data = rng.randbytes(n)
        assert sha48(data) == hashlib.sha256(data).digest()[:6], n


# ------------------------------------------------------------------------------------------- key file


def test_keygen_mode_0600_refuses_to_overwrite_and_the_header(tmp_path):
    old_umask = os.umask(0)                      # 0600 whatever the umask says
    try:
        k = tmp_path / "fleet.key"
        signing.keygen(k)
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(k.stat().st_mode) == 0o600 and len(k.read_bytes()) == 32
    key = k.read_bytes()
    with pytest.raises(TelemetryError, match="exists; a key is never overwritten"):
        signing.keygen(k)
    assert k.read_bytes() == key
    signing.keygen(tmp_path / "other.key")
    assert (tmp_path / "other.key").read_bytes() != key
    assert signing.read_key(k) == key
    h = tmp_path / "gen" / "abc_signing_key.h"
    signing.write_c_header(k, h)
    text = h.read_text()
    assert stat.S_IMODE(h.stat().st_mode) == 0o600
    assert [int(x, 16) for x in text.split("{")[1].split("}")[0].replace("u", "").split(",")] == list(key)
    os.chmod(k, 0o644)
    with pytest.raises(TelemetryError, match=r"readable by others \(mode 0644\); chmod 600") as e:
        signing.read_key(k)
    assert key.hex() not in str(e.value)
    bad = tmp_path / "short.key"
    bad.write_bytes(b"x" * 31)
    os.chmod(bad, 0o600)
    with pytest.raises(TelemetryError, match="holds 31 bytes"):
        signing.read_key(bad)


def test_signature_check_order_and_verdicts():
    chk = signing.SignatureCheck(KEY, timestamp=10_000_000)
    veh = Peer(KEY, sysid=1, compid=1, initial_timestamp=10_000_000)
    hb = m2.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3)
    a, b = veh.pack(hb), veh.pack(hb)
    assert chk.check(a, 1, 1) == signing.OK and chk.check(b, 1, 1) == signing.OK
    assert chk.check(a, 1, 1) == signing.REPLAYED
    forged = bytearray(Peer(OTHER_KEY, sysid=1, compid=1, initial_timestamp=2**47).pack(hb))
    assert chk.check(bytes(forged), 1, 1) == signing.BAD_SIGNATURE
    assert chk.check(veh.pack(hb), 1, 1) == signing.OK           # a forged far-future stamp did not lock it out
    assert chk.check(Peer(sysid=1, compid=1).pack(hb), 1, 1) == signing.UNSIGNED
    old = Peer(KEY, sysid=1, compid=1, link_id=5, initial_timestamp=10_000_000 - 6_000_001)
    assert chk.check(old.pack(hb), 1, 1) == signing.STALE
    assert chk.counts == {"ok": 3, "unsigned": 1, "bad_signature": 1, "replayed": 1, "stale": 1}
    assert struct.unpack("<Q", a[-12:-6] + b"\0\0")[0] == signing.frame_timestamp(a)[1]


# ------------------------------------------------------------------------------------- cross build


@pytest.mark.skipif(__import__("shutil").which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_make_firmware_signing_key_builds_it_in_and_never_prints_it(tmp_path):
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    key_file = tmp_path / "k.key"
    signing.keygen(key_file)
    key = key_file.read_bytes()
    b = root / "build" / "firmware"             # the top Makefile's own build directory (build output)

    def make(*extra):
        r = subprocess.run(["make", "--no-print-directory", "firmware", *extra], cwd=root,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        return r.stdout + r.stderr

    out = make(f"SIGNING_KEY={key_file}")
    hdr = b / "signing" / "abc_signing_key.h"
    assert stat.S_IMODE(hdr.stat().st_mode) == 0o600
    printed = [key.hex(), ", ".join(f"0x{x:02x}u" for x in key[:4]), "ABC_SIGNING_KEY_BYTES"]
    assert not [p for p in printed if p in out.lower() or p in out]
    assert "signing with the key in" in out and key in (b / "abc-depth.bin").read_bytes()
    for p in b.rglob("*"):                      # the key's text only in its header; its bytes only in the images
        if p.is_file() and p != hdr and p.stat().st_mtime >= key_file.stat().st_mtime:
            assert key.hex() not in p.read_bytes().decode("latin-1").lower(), p
    out = make()                                # the same build directory without the key: rebuilt, no key
    assert not hdr.exists() and key not in (b / "abc-depth.bin").read_bytes()


# ------------------------------------------------------------------------------------- reliability


def test_over_a_20_percent_damaged_link_99_percent_of_200_commands_acked_within_3_s_each_applied_once():
    """Simulated time, seeded: the logger's uplink code against the firmware's host build over a 9600-baud
    radio that damages 20 % of the uplink frames and 20 % of the downlink frames (host.telemetry.lossy)."""
    from host.telemetry.lossy import uplink_trial

    r = uplink_trial(n_commands=200, p_up=0.2, p_down=0.2, seed=13, key=KEY)
    d = r["damaged"]
    assert 0.15 < d["up"] / d["up_frames"] < 0.25 and 0.15 < d["down"] / d["down_frames"] < 0.25
    assert r["acked_within_3s"] >= 0.99
    assert r["accepted"] == 200                               # and every one in the end
    assert r["applied"] == 200                                # each acted on exactly once ...
    assert r["duplicates"] > 20                               # ... though many arrived more than once
    assert sum(c["tries"] for c in r["commands"]) > 260       # resends happened
    ref = r["refused"]                                        # damage hits the signature (after the CRC)
    assert ref["bad signature"] > 0 and ref["unsigned"] == ref["replayed"] == ref["stale"] == 0


# ------------------------------------------------------------------------- live: vehicle, relay, logger


class _SerialEnd:
    """The vehicle's pty opened like a serial device, for the relay."""

    def __init__(self, name):
        import serial

        self.s = serial.serial_for_url(name, timeout=0)

    def read(self):
        return self.s.read(4096)

    def write(self, data):
        self.s.write(data)

    def close(self):
        self.s.close()


def test_live_signed_vehicle_and_logger_through_a_corrupting_relay(tmp_path):
    import json
    import select
    import signal as sig
    import subprocess
    import sys
    import time
    from pathlib import Path

    from host.telemetry.lossy import CorruptingRelay
    from host.vehicle import PtyPort

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o600)
    veh = subprocess.Popen([sys.executable, "-m", "host.cli", "vehicle", "--pty", "--key", str(key_file),
                            "--speed", "2"], cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    relay = near = far = None
    try:
        assert select.select([veh.stdout], [], [], 120)[0], "the simulated vehicle printed no pty"
        far = _SerialEnd(veh.stdout.readline().strip())
        near = PtyPort()
        relay = CorruptingRelay(near, far, p_ab=0.2, p_ba=0.02, seed=5)   # 20 % of the uplink damaged
        relay.start()

        def log(*args, timeout=90):
            return subprocess.run([sys.executable, "-m", "host.telemetry", "log", "--port", near.name, "--quiet",
                                   "--json-summary", *args], cwd=root, env=env, capture_output=True, text=True,
                                  timeout=timeout)

        csv = tmp_path / "s.csv"

        def applied():
            """10 whole rows, the last one at the set-point and armed (an event, not a wall-clock duration)."""
            if not csv.exists():
                return False
            text = csv.read_text()
            lines = text[:text.rfind("\n") + 1].splitlines()
            last = dict(zip(lines[0].split(","), lines[-1].split(","))) if len(lines) > 10 else {}
            return last.get("armed") == "1" and float(last["setpoint_m"]) == pytest.approx(0.7)

        lg = subprocess.Popen([sys.executable, "-m", "host.telemetry", "log", "--port", near.name, "--quiet",
                               "--json-summary", "--out", str(csv), "--key", str(key_file), "--setpoint", "0.7",
                               "--arm"],
                              cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 240
        while time.monotonic() < t_end and lg.poll() is None and not applied():
            time.sleep(0.05)
        lg.send_signal(sig.SIGINT)
        out, errs = lg.communicate(timeout=60)
        r = subprocess.CompletedProcess(lg.args, lg.returncode, out, errs)
        assert r.returncode == 0, r.stderr
        summ = json.loads(r.stdout)
        assert [c["result"] for c in summ["commands"]] == ["accepted", "accepted"]
        s = summ["signing"]
        assert s["ok"] > 20 and s["unsigned"] == 0 and s["stale"] == 0
        lines = csv.read_text().splitlines()
        last = dict(zip(lines[0].split(","), lines[-1].split(",")))
        assert summ["rows"] >= 5 and float(last["setpoint_m"]) == pytest.approx(0.7) and last["armed"] == "1"
        assert KEY.hex() not in r.stderr + r.stdout + csv.read_text()
        # the same link without the key: the vehicle ignores the unsigned set-point; the logger says why
        r = log("--out", str(tmp_path / "u.csv"), "--setpoint", "0.9")
        assert r.returncode == 1 and "no COMMAND_ACK after 8 sends" in r.stderr and "give --key" in r.stderr
        assert json.loads(r.stdout)["rows"] == 0                 # signed frames are not taken without the key
    finally:
        if relay is not None:
            relay.stop.set()
            relay.join(2)
        veh.send_signal(sig.SIGINT)
        try:
            _, err = veh.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            veh.kill()
            err = ""
        for end in (near, far):
            if end is not None:
                end.close()
    assert "signing (key " in err and KEY.hex() not in err
    assert "uplink commands refused:" in err and " unsigned" in err
    assert relay.damaged["ab"] > 0


def test_the_signed_link_budget_of_the_bundled_profiles():
    from codegen.telemetry import MAVLINK2_SIGNATURE, budget

    for name in ("paper", "pid"):
        p = load_profile(name)
        u, s = budget(p), budget(p, signed=True)
        per_s = sum(r["per_s"] for r in u["messages"].values())
        assert s["total_bytes_per_s"] == pytest.approx(u["total_bytes_per_s"] + MAVLINK2_SIGNATURE * per_s)
        assert s["total_bytes_per_s"] <= s["allowed_bytes_per_s"]          # 478 of 480 B/s: it still fits
    fw = new_fw()
    Peer(KEY)                                                             # (the vehicle signs without a peer too)
    fw.run_until(fw.t_us + 1_200_000)
    _, msgs = decode_all(drain(fw), KEY)
    for m in msgs:
        raw = m.get_msgbuf()
        assert raw[2] & 1 and len(raw) == 12 + MAVLINK2_SIGNATURE + raw[1]
