"""The firmware's MAVLink (host build of the real application): golden frames against pymavlink,
the uplink commands with their acks and refusals, and the link budget."""
import math

import pytest
from pymavlink.dialects.v20 import common as m2

from codegen.profile import ProfileError, load_profile
from codegen.telemetry import ABCSTATE_FIELDS, budget, check_budget
from host.firmware_sim import FirmwareSim
from host.plant import load_plant


def drain(fw):
    buf = fw.ffi.new("uint8_t[]", 4096)
    out = b""
    while True:
        n = fw.lib.host_uart_take(buf, 4096)
        if not n:
            return out
        out += bytes(fw.ffi.buffer(buf, n))


def parse(data):
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    msgs = mav.parse_buffer(data) or []
    return mav, msgs


@pytest.fixture(scope="module")
def stream():
    fw = FirmwareSim(load_profile(), load_plant(), z0=0.5)
    fw.lib.host_set_setpoint(600_000)
    fw.run_until(5_000_000)
    fw.sensor.faults.nack_read = -1  # a sensor fault for 1.5 s: STATUSTEXT, CRITICAL heartbeats
    fw.run_until(6_500_000)
    fw.sensor.faults.nack_read = 0
    fw.run_until(8_000_000)
    return fw, drain(fw)


def test_every_frame_equals_pymavlinks_encoding(stream):
    _, data = stream
    mav, msgs = parse(data)
    assert mav.total_receive_errors == 0 and len(msgs) > 30
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "DEBUG_FLOAT_ARRAY", "STATUSTEXT"} <= types
    enc = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    rebuilt = b""
    for msg in msgs:
        enc.seq = msg.get_seq()
        rebuilt += msg.pack(enc)  # pymavlink's own encoder: header, trimmed payload, CRC with crc_extra
    assert rebuilt == data  # byte for byte, every frame


def test_contents(stream):
    fw, data = stream
    _, msgs = parse(data)
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert 7 <= len(hb) <= 9 and all(h.type == m2.MAV_TYPE_SUBMARINE for h in hb)  # 1 Hz over 8 s
    st = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert 7 <= len(st) <= 9 and all(s.name == "ABCSTATE" and s.array_id == 1 for s in st)  # 1 Hz (the radio's budget)
    last = dict(zip(ABCSTATE_FIELDS, st[-1].data))
    assert last["setpoint_m"] == pytest.approx(0.6)
    assert last["error_m"] == pytest.approx(last["depth_m"] - last["setpoint_m"], abs=1e-6)
    assert last["mode"] == 1 and last["armed"] == 1
    fw.take_log()
    depth_um, _, time_us, _ = fw.log
    t_frame = st[-1].time_usec
    near = [d * 1e-6 for d, t in zip(depth_um, time_us) if t_frame - 100_000 <= t <= t_frame + 60_000]
    assert near and min(near) - 3e-3 <= last["depth_m"] <= max(near) + 3e-3
    servo = [m for m in msgs if m.get_type() == "SERVO_OUTPUT_RAW"][-1]   # every 2nd period (codegen/telemetry.py)
    same = [dict(zip(ABCSTATE_FIELDS, s.data)) for s in st if s.time_usec == servo.time_usec]
    assert same and servo.servo1_raw == int(same[0]["pwm_us"])
    pres = [m for m in msgs if m.get_type() == "SCALED_PRESSURE"][-1]
    assert pres.temperature == 1500 and 1000 < pres.press_abs < 1200
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("fault" in t for t in texts) and any("depth control" in t for t in texts)
    crit = [h for h in hb if h.system_status == m2.MAV_STATE_CRITICAL]
    assert crit, "a heartbeat reflects the fault"


def send(fw, msg):
    enc = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    b = msg.pack(enc)
    fw.lib.host_uart_give(b, len(b))
    fw.run_until(fw.t_us + 20_000)
    _, msgs = parse(drain(fw))
    return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def setpoint_msg(z, frame=m2.MAV_FRAME_LOCAL_NED, mask=0b0000110111111011):
    return m2.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, 0, 0, z, 0, 0, 0, 0, 0, 0, 0, 0)


def test_uplink_setpoint_arm_disarm_and_refusals():
    fw = FirmwareSim(load_profile(), load_plant(), z0=0.5)
    fw.run_until(4_000_000)
    drain(fw)
    ack = send(fw, setpoint_msg(0.9))
    assert ack and ack[0].command == 84 and ack[0].result == m2.MAV_RESULT_ACCEPTED and ack[0].target_system == 255
    assert fw.get("SETPOINT_UM") == 900_000
    for bad in (setpoint_msg(7.5), setpoint_msg(-0.2), setpoint_msg(float("nan")), setpoint_msg(0.7, frame=8),
                setpoint_msg(0.7, mask=0b0000110111111111)):
        ack = send(fw, bad)
        assert ack and ack[0].result == m2.MAV_RESULT_DENIED
        assert fw.get("SETPOINT_UM") == 900_000
    ack = send(fw, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    assert ack[0].command == 400 and ack[0].result == m2.MAV_RESULT_ACCEPTED and fw.telem("ARMED") == 0
    fw.run_until(fw.t_us + 200_000)
    assert fw.get("PWM") == 1500  # disarmed: neutral
    ack = send(fw, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.5, 0, 0, 0, 0, 0, 0))
    assert ack[0].result == m2.MAV_RESULT_DENIED
    ack = send(fw, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
    assert ack[0].result == m2.MAV_RESULT_UNSUPPORTED
    ack = send(fw, m2.MAVLink_command_long_message(7, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ack == []  # another vehicle's command: ignored
    ack = send(fw, m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ack[0].result == m2.MAV_RESULT_ACCEPTED and fw.telem("ARMED") == 1
    assert fw.telem("REFUSED") == 7  # refused: 5 set-points, 1 bad arm value, 1 unsupported


def test_a_damaged_uplink_frame_is_ignored():
    fw = FirmwareSim(load_profile(), load_plant(), z0=0.5)
    fw.run_until(4_000_000)
    drain(fw)
    b = bytearray(setpoint_msg(0.9).pack(m2.MAVLink(None, srcSystem=255, srcComponent=190)))
    b[20] ^= 0x40
    fw.lib.host_uart_give(bytes(b), len(b))
    fw.run_until(fw.t_us + 50_000)
    _, msgs = parse(drain(fw))
    assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"] and fw.get("SETPOINT_UM") != 900_000


def test_link_budget_computed_and_enforced():
    p = load_profile()
    b = check_budget(p)
    assert b["total_bytes_per_s"] == pytest.approx(sum(r["bytes"] * r["per_s"] for r in b["messages"].values()))
    assert b["total_bytes_per_s"] <= 0.5 * 9600 / 10
    with pytest.raises(ProfileError, match=r"\[telemetry\] rate_hz"):
        check_budget(p.with_changes(telemetry={"rate_hz": 5.0}))
    assert budget(p.with_changes(telemetry={"rate_hz": 5.0, "baud": 57600}))["share_used"] < 0.5
    from codegen.generate import render

    with pytest.raises(ProfileError):
        render(p.with_changes(telemetry={"rate_hz": 5.0}))
    assert math.isclose(b["link_bytes_per_s"], 960.0)
