"""Issue 25: the uplink's signing clock and stream slots, the parameter stream's pacing, PARAM_SET's type and
float checks, oversize payloads, broadcast commands and the SYSID_MYGCS change, each through the firmware's
host build with pymavlink as the ground station (docs/telemetry.md, "Uplink policy", "Signing", "Parameters").

Every refusal is checked by its effect (nothing changed, no ack or the value in force answered) and by its
counter; the windows the firmware states are read from its headers."""
import random
import re
import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2
from pymavlink.generator.mavcrc import x25crc

from codegen import telemetry as tm
from codegen.contract import PARAMS
from codegen.profile import load_profile
from codegen.resources import firmware_dir
from host.firmware_sim import FirmwareSim
from host.plant import load_plant
from host.telemetry import signing

KEY = bytes(random.Random(2525).randrange(256) for _ in range(32))
MASK = 0b0000110111111011
TICKS_PER_S = 100_000   # the signing timestamp's unit is 10 us


def c_define(rel: str, name: str) -> int:
    m = re.search(rf"#define {name} (\d+)u", (firmware_dir() / rel).read_text())
    assert m, name
    return int(m.group(1))


AHEAD_S = c_define("app/telemetry.h", "TELEM_SIGN_AHEAD_MAX_S")
STALE_S = c_define("app/telemetry.h", "TELEM_SIGN_STALE_MAX_S")
SAVE_S = c_define("app/telemetry.h", "TELEM_SIGN_SAVE_S")
CONFIRM_S = c_define("app/gcs_link.h", "PARAM_GCS_CONFIRM_S")


class Peer:
    """A ground station (or another system): pymavlink's MAVLink object, signed by mavutil's setup_signing."""

    def __init__(self, key=None, sysid=255, compid=190, link_id=0, initial_timestamp=None):
        self.mav = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            mavutil.mavfile.setup_signing(self, key, sign_outgoing=True, link_id=link_id,
                                          initial_timestamp=initial_timestamp)

    def pack(self, msg) -> bytes:
        raw = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return raw

    @property
    def ts(self) -> int:
        return self.mav.signing.timestamp


def drain(fw) -> bytes:
    buf = fw.ffi.new("uint8_t[]", 4096)
    out = b""
    while True:
        n = fw.lib.host_uart_take(buf, 4096)
        if not n:
            return out
        out += bytes(fw.ffi.buffer(buf, n))


def decode_all(data, key=None):
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.timestamp = 0
    return mav, [m for m in (mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def count(fw, name):
    return fw.lib.telem_count(getattr(fw.lib, "TELEM_COUNT_" + name))


def clock(fw) -> int:
    return count(fw, "SIGN_TIMESTAMP_LO") | count(fw, "SIGN_TIMESTAMP_HI") << 32


def give(fw, raw: bytes, us=30_000, key=None):
    """Feed uplink bytes, run `us`; every frame the vehicle sent meanwhile."""
    fw.lib.host_uart_give(raw, len(raw))
    fw.run_until(fw.t_us + us)
    return decode_all(drain(fw), key)[1]


def run_collect(fw, us, key=None):
    """Run `us`, draining the UART every 100 ms (its buffer holds 4 KB); every frame sent meanwhile."""
    out, t_end = [], fw.t_us + us
    while fw.t_us < t_end:
        fw.run_until(min(t_end, fw.t_us + 100_000))
        out += decode_all(drain(fw), key)[1]
    return out


def acks(msgs):
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def values(msgs):
    return [m for m in msgs if m.get_type() == "PARAM_VALUE"]


def setpoint(z, t_ms=1, target=1):
    return m2.MAVLink_set_position_target_local_ned_message(t_ms, target, 1, m2.MAV_FRAME_LOCAL_NED, MASK,
                                                             0, 0, z, 0, 0, 0, 0, 0, 0, 0, 0)


def arm(on, target=1):
    return m2.MAVLink_command_long_message(target, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if on else 0.0,
                                           0, 0, 0, 0, 0, 0)


def heartbeat():
    return m2.MAVLink_heartbeat_message(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def pindex(name):
    return next(i for i, q in enumerate(PARAMS) if q.name == name)


def new_fw(key=KEY, param_file=None):
    fw = FirmwareSim(load_profile(), load_plant(), z0=0.5, key=key, param_file=param_file)
    fw.run_until(3_500_000)   # the arming time: in control, armed
    drain(fw)
    return fw


@pytest.fixture(scope="module")
def signed_build():
    FirmwareSim(load_profile(), load_plant(), z0=0.5, key=KEY)


# ------------------------------------------------------------------------------ Finding 2: the clock's jump


def test_a_far_future_frame_moves_no_clock_and_a_later_ground_station_is_still_taken(signed_build):
    fw = new_fw()
    gcs = Peer(KEY)
    assert acks(give(fw, gcs.pack(setpoint(0.9)))) == [(84, m2.MAV_RESULT_ACCEPTED)]
    c0 = clock(fw)
    assert c0 >= gcs.ts - 1
    # another component of the ground station, its clock ten years ahead, signed with the key
    far = Peer(KEY, compid=191, initial_timestamp=gcs.ts + 10 * 365 * 86400 * TICKS_PER_S)
    give(fw, far.pack(heartbeat()))
    assert acks(give(fw, far.pack(setpoint(1.5, t_ms=2)))) == [] and fw.get("SETPOINT_UM") == 900_000
    assert count(fw, "RX_FUTURE") == 1
    assert clock(fw) - c0 < TICKS_PER_S                     # 60 ms of local time, not ten years
    # inside the window: taken, the clock moves with it; just past it: refused
    near = Peer(KEY, compid=192, initial_timestamp=clock(fw) + (AHEAD_S - 5) * TICKS_PER_S)
    assert acks(give(fw, near.pack(setpoint(1.0, t_ms=3)))) == [(84, m2.MAV_RESULT_ACCEPTED)]
    assert clock(fw) >= near.ts - 1
    past = Peer(KEY, compid=193, initial_timestamp=clock(fw) + (AHEAD_S + 5) * TICKS_PER_S)
    assert acks(give(fw, past.pack(setpoint(1.5, t_ms=4)))) == [] and count(fw, "RX_FUTURE") == 2
    # a ground station joining now on another link, its clock where the first one's is: not stale
    late = Peer(KEY, link_id=2, initial_timestamp=gcs.ts + 1)
    assert acks(give(fw, late.pack(setpoint(1.1, t_ms=5)))) == [(84, m2.MAV_RESULT_ACCEPTED)]
    assert fw.get("SETPOINT_UM") == 1_100_000 and count(fw, "RX_STALE") == 0
    assert AHEAD_S < STALE_S


def test_a_first_frame_near_2_48_is_refused_and_every_downlink_frame_stays_valid(signed_build):
    fw = new_fw()
    edge = Peer(KEY, initial_timestamp=(1 << 48) - 2_000)
    give(fw, edge.pack(heartbeat()))
    assert acks(give(fw, edge.pack(arm(False)))) == [] and fw.telem("ARMED") == 1
    assert count(fw, "RX_FUTURE") == 1 and clock(fw) < 1 << 40
    fw.run_until(fw.t_us + 3_000_000)                        # 3 s of frames fit the host UART's 4 KB
    mav, msgs = decode_all(drain(fw), KEY)                   # pymavlink checks every signature and timestamp
    assert len(msgs) >= 9 and mav.signing.goodsig_count == len(msgs) and mav.signing.badsig_count == 0
    # the real ground station afterwards
    gcs = Peer(KEY)
    assert acks(give(fw, gcs.pack(arm(False)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]


# ------------------------------------------------------------------------------ Finding 1: replay after a reboot


def floor_ts(fw) -> int:
    return count(fw, "SIGN_FLOOR_LO") | count(fw, "SIGN_FLOOR_HI") << 32


def test_a_frame_signed_before_a_reboot_is_refused_after_it_and_the_ground_station_goes_on(tmp_path, signed_build):
    fw = new_fw(param_file=tmp_path / "params.bin")
    assert floor_ts(fw) == 0 and clock(fw) < 10 * TICKS_PER_S          # nothing stored: as before
    gcs = Peer(KEY)
    t0 = gcs.ts - fw.t_us // 10

    def send(msg, us=30_000):
        """The ground station's clock runs with the vehicle's time (both are real time)."""
        gcs.mav.signing.timestamp = max(gcs.ts, t0 + fw.t_us // 10)
        raw = gcs.pack(msg)
        return raw, give(fw, raw, us)

    # 150 s of a ground station: one HEARTBEAT a second; then a set-point and a disarm, recorded by a listener
    first = None
    for _ in range(150):
        raw, _ = send(heartbeat(), 1_000_000)
        first = first if first is not None else gcs.ts - 1
    sp, msgs = send(setpoint(0.9, t_ms=10))
    assert acks(msgs) == [(84, m2.MAV_RESULT_ACCEPTED)] and fw.get("SETPOINT_UM") == 900_000
    dis, msgs = send(arm(False))
    assert acks(msgs) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)] and fw.telem("ARMED") == 0
    last = gcs.ts - 1
    # the clock was stored when an accepted frame found it moved more than SAVE_S: at the first frame, then
    # once per SAVE_S (+ up to a second: the heartbeats' spacing) of the ground station's time
    span_s = (last - first) / TICKS_PER_S
    saves = count(fw, "SIGN_SAVES")
    assert int(span_s // (SAVE_S + 1)) + 1 <= saves <= int(span_s // SAVE_S) + 1
    assert fw.lib.host_param_stat(fw.lib.PARAMS_STAT_WRITES) == saves
    # a reset (a watchdog, a power cut); the arming time: armed again, the profile's set-point
    fw.power_cycle()
    fw.run_until(fw.t_us + 3_500_000)
    drain(fw)
    sp0 = fw.get("SETPOINT_UM")
    assert fw.telem("ARMED") == 1 and sp0 != 900_000
    floor = floor_ts(fw)
    assert last < floor <= last + SAVE_S * TICKS_PER_S             # every frame before the reset is under it
    assert floor <= clock(fw) < floor + 10 * TICKS_PER_S           # the clock starts there, no further
    # the recorded frames, replayed before the ground station's first new one: refused, nothing changes
    assert acks(give(fw, sp)) == [] and fw.get("SETPOINT_UM") == sp0
    assert acks(give(fw, dis)) == [] and fw.telem("ARMED") == 1
    assert count(fw, "RX_BEFORE_FLOOR") == 2 and count(fw, "CMDS_APPLIED") == 0
    # the ground station goes on: its frames under the floor are refused too, until its clock passes it
    t_new, refused = t0 + fw.t_us // 10, count(fw, "RX_BEFORE_FLOOR")  # its clock at its first new frame
    while True:
        _, msgs = send(arm(False), 1_000_000)
        if acks(msgs):
            break
        assert count(fw, "RX_BEFORE_FLOOR") == refused + 1 and fw.telem("ARMED") == 1
        refused += 1
    assert acks(msgs) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)] and fw.telem("ARMED") == 0
    assert gcs.ts - 1 > floor and (gcs.ts - 1 - t_new) / TICKS_PER_S <= SAVE_S   # locked out at most SAVE_S
    assert refused - 2 == (floor - t_new) // TICKS_PER_S + 1          # each of its frames a second apart under it
    assert acks(send(setpoint(0.7, t_ms=11))[1]) == [(84, m2.MAV_RESULT_ACCEPTED)]
    assert fw.get("SETPOINT_UM") == 700_000


# ------------------------------------------------------------------------------ Finding 3: stream slots


def test_only_ground_station_ids_hold_slots_and_the_least_recently_used_is_evicted(signed_build):
    fw = new_fw()
    gcs = Peer(KEY)
    assert acks(give(fw, gcs.pack(setpoint(0.9)))) == [(84, m2.MAV_RESULT_ACCEPTED)]
    # 20 other systems with the fleet key (other vehicles): refused as not a ground station, no slot taken
    for s in range(2, 22):
        assert acks(give(fw, Peer(KEY, sysid=s).pack(setpoint(1.5, t_ms=s)))) == []
    assert count(fw, "RX_NOT_GCS") == 20
    # 24 new streams of the ground station's id, more than any slot table: every one taken
    for c in range(100, 124):
        p = Peer(KEY, compid=c)
        assert acks(give(fw, p.pack(setpoint(0.5 + c / 1000, t_ms=c)))) == [(84, m2.MAV_RESULT_ACCEPTED)], c
    assert fw.get("SETPOINT_UM") == 623_000 and count(fw, "RX_STALE") == 0
    # the real ground station's stream was the least recently used: evicted, and taken again as new
    good = gcs.pack(setpoint(0.8, t_ms=200))
    assert acks(give(fw, good)) == [(84, m2.MAV_RESULT_ACCEPTED)]
    # its stream is held again: the same bytes once more are a replay
    assert acks(give(fw, good)) == [] and count(fw, "RX_REPLAYED") == 1 and fw.get("SETPOINT_UM") == 800_000


# ------------------------------------------------------------------------------ Finding 4: the pacing


def test_a_param_set_burst_is_paced_and_does_not_silence_the_parameter_list():
    prof = load_profile()
    fw = new_fw(key=None)
    gcs = Peer()
    n = fw.lib.host_param_count()
    b = tm.budget(prof)
    share, frame = b["param_bytes_per_s"], b["param_frame_bytes"]
    link_bps = prof.telemetry["baud"] / 10
    # 2,000 refused PARAM_SETs as fast as the 9600-baud uplink carries them
    raws = [gcs.pack(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 5.0, m2.MAV_PARAM_TYPE_REAL32))
            for _ in range(2000)]
    t0, sent, answers, i = fw.t_us, 0.0, [], 0
    while i < len(raws):
        sent += link_bps * 0.01
        while i < len(raws) and sent >= len(raws[i]):
            fw.lib.host_uart_give(raws[i], len(raws[i]))
            sent -= len(raws[i])
            i += 1
        fw.run_until(fw.t_us + 10_000)
        answers += values(decode_all(drain(fw))[1])
    burst_s = (fw.t_us - t0) / 1e6
    assert burst_s >= sum(map(len, raws)) / link_bps - 0.1
    # the answers' bytes took at most the stream's share of the link (+ one frame of credit, one of debt)
    assert len(answers) > 0 and all(m.param_value == pytest.approx(prof.gate["noise_m"]) for m in answers)
    assert sum(len(m.get_msgbuf()) for m in answers) <= share * burst_s + 2 * frame
    # then the whole list, in the time its bytes take at that share (+ the debt and the queued answer)
    t1, got = fw.t_us, {}
    fw.lib.host_uart_give(raw := gcs.pack(m2.MAVLink_param_request_list_message(1, 1)), len(raw))
    while fw.t_us - t1 < 30_000_000 and len(got) < n:
        fw.run_until(fw.t_us + 10_000)
        for m in values(decode_all(drain(fw))[1]):
            got.setdefault(m.param_index, fw.t_us - t1)
    assert sorted(got) == list(range(n))
    assert max(got.values()) <= (n + 2) * frame / share * 1e6
    assert fw.lib.host_param_get(pindex("GATE_NOISE_M")) == pytest.approx(prof.gate["noise_m"])


# ------------------------------------------------------------------------------ Finding 7: type and float class


def test_param_set_refuses_another_type_subnormals_and_minus_zero():
    fw = new_fw(key=None)
    gcs = Peer()
    i = pindex("ARMING_S")
    before = fw.lib.host_param_get(i)
    int3 = struct.unpack("<f", struct.pack("<i", 3))[0]       # an INT32 3's bits: 4.2e-45 as a float
    for value, ptype in ((int3, m2.MAV_PARAM_TYPE_INT32), (3.0, m2.MAV_PARAM_TYPE_INT32),
                         (1e-40, m2.MAV_PARAM_TYPE_REAL32), (-0.0, m2.MAV_PARAM_TYPE_REAL32)):
        out = values(give(fw, gcs.pack(m2.MAVLink_param_set_message(1, 1, b"ARMING_S", value, ptype)), 300_000))
        assert [struct.pack("<f", m.param_value) for m in out] == [struct.pack("<f", before)], (value, ptype)
        assert struct.pack("<f", fw.lib.host_param_get(i)) == struct.pack("<f", before)
    out = values(give(fw, gcs.pack(m2.MAVLink_param_set_message(1, 1, b"ARMING_S", 2.0, 9)), 300_000))
    assert [m.param_value for m in out] == [2.0] and fw.lib.host_param_get(i) == 2.0
    assert fw.telem("REFUSED") == 4


# ------------------------------------------------------------------------------ Finding 8: oversize payloads


COMMAND_LONG_WIRE = "<7fHBBB"   # param1..7, command, target_system, target_component, confirmation


def oversize(msg, mav, length=255):
    """msg as a MAVLink 2 frame whose payload is padded to `length` bytes (not zeros), with a valid CRC."""
    full = struct.pack(COMMAND_LONG_WIRE, *(getattr(msg, f) for f in msg.ordered_fieldnames))
    body = full + bytes([0x55]) * (length - len(full))
    hdr = struct.pack("<BBBBBBB", length, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg.id & 0xFF) + \
        struct.pack("<H", msg.id >> 8)
    crc = x25crc(hdr + body)
    crc.accumulate(bytes([msg.crc_extra]))
    mav.seq = (mav.seq + 1) % 256
    return b"\xfd" + hdr + body + struct.pack("<H", crc.crc)


def test_an_oversize_payload_is_refused_and_a_trimmed_one_taken():
    fw = new_fw(key=None)
    gcs = Peer()
    raw = oversize(arm(False), gcs.mav)
    assert len(raw) == 12 + 255
    # pymavlink itself reads it as a COMMAND_LONG with a good CRC: only the length is wrong
    _, ms = decode_all(raw)
    assert [m.get_type() for m in ms] == ["COMMAND_LONG"] and ms[0].command == m2.MAV_CMD_COMPONENT_ARM_DISARM
    assert acks(give(fw, raw)) == [] and fw.telem("ARMED") == 1 and count(fw, "RX_OVERSIZE") == 1
    trimmed = gcs.pack(arm(False))     # param1 0 ... : MAVLink 2 trims the trailing zeros, below the minimum length
    assert trimmed[1] < struct.calcsize(COMMAND_LONG_WIRE)
    assert acks(give(fw, trimmed)) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]
    assert fw.telem("ARMED") == 0 and count(fw, "RX_OVERSIZE") == 1


# ------------------------------------------------------------------------------ Finding 9: broadcast


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_broadcast_state_changes_are_refused_reads_answered(key, signed_build):
    fw = new_fw(key=key)
    gcs = Peer(key)
    i = pindex("GATE_NOISE_M")
    noise = fw.lib.host_param_get(i)
    assert acks(give(fw, gcs.pack(arm(False, target=0)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_DENIED)]
    assert fw.telem("ARMED") == 1
    mode = m2.MAVLink_command_long_message(0, 0, m2.MAV_CMD_DO_SET_MODE, 0, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                           19, 0, 0, 0, 0, 0)
    assert acks(give(fw, gcs.pack(mode))) == [(m2.MAV_CMD_DO_SET_MODE, m2.MAV_RESULT_DENIED)]
    assert fw.get("DEPTH_HOLD") == 1
    assert acks(give(fw, gcs.pack(setpoint(1.3, t_ms=7, target=0)))) == [(84, m2.MAV_RESULT_DENIED)]
    assert fw.get("SETPOINT_UM") != 1_300_000
    out = values(give(fw, gcs.pack(m2.MAVLink_param_set_message(0, 0, b"GATE_NOISE_M", 0.003, 9)), 300_000))
    assert [m.param_value for m in out] == [pytest.approx(noise)] and fw.lib.host_param_get(i) == noise
    # what only reads is answered broadcast
    out = values(give(fw, gcs.pack(m2.MAVLink_param_request_read_message(0, 0, b"GATE_NOISE_M", -1)), 1_000_000))
    assert [m.param_id for m in out] == ["GATE_NOISE_M"]
    req = m2.MAVLink_command_long_message(0, 0, m2.MAV_CMD_REQUEST_MESSAGE, 0, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                          0, 0, 0, 0, 0, 0)
    assert acks(give(fw, gcs.pack(req))) == [(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAV_RESULT_ACCEPTED)]
    # addressed to this vehicle: taken
    assert acks(give(fw, gcs.pack(arm(False)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]
    assert fw.telem("ARMED") == 0


# ------------------------------------------------------------------------------ Finding 6: SYSID_MYGCS


def set_gcs(fw, peer, value):
    return values(give(fw, peer.pack(m2.MAVLink_param_set_message(1, 1, b"SYSID_MYGCS", float(value), 9)), 300_000))


def test_a_new_sysid_mygcs_takes_effect_only_once_heard_else_it_reverts(tmp_path):
    pf = tmp_path / "params.bin"
    fw = new_fw(key=None, param_file=pf)
    i = pindex("SYSID_MYGCS")
    old, new = Peer(sysid=255), Peer(sysid=254)
    assert [m.param_value for m in set_gcs(fw, old, 254)] == [254.0]        # answered with the new value
    # the station that set it is not locked out meanwhile; the new one is not heard
    assert acks(give(fw, old.pack(arm(False)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]
    msgs = run_collect(fw, CONFIRM_S * 1_000_000 + 1_500_000)
    assert [m.param_value for m in values(msgs) if m.param_id == "SYSID_MYGCS"] == [255.0]
    assert any("SYSID_MYGCS" in m.text for m in msgs if m.get_type() == "STATUSTEXT")
    assert fw.lib.host_param_get(i) == 255.0
    before = count(fw, "RX_NOT_GCS")
    assert acks(give(fw, new.pack(arm(True)))) == [] and count(fw, "RX_NOT_GCS") == before + 1
    assert acks(give(fw, old.pack(arm(True)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]
    fw.power_cycle()
    assert fw.lib.host_param_get(i) == 255.0                                # nothing was stored
    # again, and the new station is heard in time: in force, stored, the old one is out
    fw.run_until(fw.t_us + 3_500_000)
    set_gcs(fw, old, 254)
    give(fw, new.pack(heartbeat()))
    assert fw.lib.host_param_get(i) == 254.0
    assert acks(give(fw, old.pack(arm(False)))) == []
    assert acks(give(fw, new.pack(arm(False)))) == [(m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_RESULT_ACCEPTED)]
    fw.power_cycle()
    fw.run_until(fw.t_us + 3_500_000)
    assert fw.lib.host_param_get(i) == 254.0
    # the way back: the new station sets the old id, which is heard
    set_gcs(fw, new, 255)
    give(fw, old.pack(heartbeat()))
    assert fw.lib.host_param_get(i) == 255.0
