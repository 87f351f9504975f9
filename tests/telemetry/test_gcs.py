"""What a ground station expects of the vehicle (issue 14), through the host build of the whole firmware:
ArduSub's mode numbers as pymavlink names them, SYS_STATUS, VFR_HUD, AUTOPILOT_VERSION, PROTOCOL_VERSION,
PING, TIMESYNC, acks for every COMMAND_LONG / COMMAND_INT, SET_MODE, empty mission lists, the parameter
protocol with its pacing, and the parameters' flash log (power cycle, damage, a write cut short)."""
import math
import struct
import zlib
from importlib import metadata

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2
from pymavlink.generator.mavcrc import x25crc

from codegen import telemetry as tm
from codegen.contract import PARAMS, params_layout, params_values, settings_values
from codegen.profile import load_profile
from codegen.resources import firmware_dir
from host.firmware_sim import FirmwareSim
from host.plant import load_plant


class Link:
    """The host build with a ground station (system 255) on its UART; simulated time."""

    def __init__(self, param_file=None, profile="paper"):
        self.fw = FirmwareSim(load_profile(profile), load_plant(), z0=0.5, param_file=param_file)
        self.buf = self.fw.ffi.new("uint8_t[]", 4096)
        self.enc = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = m2.MAVLink(None)
        self.rx.robust_parsing = True
        self.raw = b""

    def send(self, msg):
        b = msg.pack(self.enc)
        self.fw.lib.host_uart_give(b, len(b))

    def run(self, us):
        """Run `us` of vehicle time; the frames sent meanwhile, each with the vehicle time it left at (10 ms)."""
        out, t_end = [], self.fw.t_us + us
        while self.fw.t_us < t_end:
            self.fw.run_until(min(t_end, self.fw.t_us + 10_000))
            n = self.fw.lib.host_uart_take(self.buf, 4096)
            if n:
                data = bytes(self.fw.ffi.buffer(self.buf, n))
                self.raw += data
                for m in self.rx.parse_buffer(data) or []:
                    m._t_us = self.fw.t_us
                    out.append(m)
        return out

    def ask(self, msg, us=300_000):
        self.send(msg)
        return self.run(us)


def of(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


def cmd(command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return m2.MAVLink_command_long_message(1, 1, command, 0, *p)


@pytest.fixture()
def link():
    lk = Link()
    lk.run(4_000_000)   # arming (3 s) and control
    return lk


def test_heartbeat_modes_named_by_pymavlink(link):
    hb = of(link.run(2_000_000), "HEARTBEAT")
    assert hb and all(h.type == m2.MAV_TYPE_SUBMARINE and h.autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA for h in hb)
    h = hb[-1]
    assert mavutil.mode_string_v10(h) == "ALT_HOLD" and h.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.base_mode & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    mapping = mavutil.mode_mapping_bynumber(m2.MAV_TYPE_SUBMARINE)
    # DO_SET_MODE (what pymavlink's set_mode and MAVProxy's `mode` send) and SET_MODE
    out = link.ask(cmd(m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19), 1_200_000)
    assert [(a.command, a.result) for a in of(out, "COMMAND_ACK")] == [(176, m2.MAV_RESULT_ACCEPTED)]
    assert mavutil.mode_string_v10(of(out, "HEARTBEAT")[-1]) == mapping[19] == "MANUAL"
    link.run(200_000)
    assert link.fw.get("PWM") == 1500 and link.fw.get("DEPTH_HOLD") == 0   # MANUAL: neutral
    out = link.ask(m2.MAVLink_set_mode_message(1, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2), 1_200_000)
    assert [(a.command, a.result) for a in of(out, "COMMAND_ACK")] == [(11, m2.MAV_RESULT_ACCEPTED)]
    assert mavutil.mode_string_v10(of(out, "HEARTBEAT")[-1]) == "ALT_HOLD"
    # SURFACE is the failsafe's (denied), a mode the firmware does not have is unsupported
    for mode, result in ((9, m2.MAV_RESULT_DENIED), (0, m2.MAV_RESULT_UNSUPPORTED), (3, m2.MAV_RESULT_UNSUPPORTED)):
        out = link.ask(cmd(m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))
        assert [a.result for a in of(out, "COMMAND_ACK")] == [result]
    # disarm: the armed bit goes, the mode stays; a sensor fault: SURFACE
    out = link.ask(cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0), 1_200_000)
    h = of(out, "HEARTBEAT")[-1]
    assert not h.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED and mavutil.mode_string_v10(h) == "ALT_HOLD"
    link.ask(cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    link.fw.sensor.faults.nack_read = -1
    out = link.run(1_500_000)
    link.fw.sensor.faults.nack_read = 0
    assert mavutil.mode_string_v10(of(out, "HEARTBEAT")[-1]) == "SURFACE"
    assert of(out, "HEARTBEAT")[-1].system_status == m2.MAV_STATE_CRITICAL
    assert mavutil.mode_string_v10(of(link.run(2_000_000), "HEARTBEAT")[-1]) == "ALT_HOLD"   # recovered


def test_sys_status_and_vfr_hud(link):
    link.fw.sensor.faults.nack_read = 2     # two bus errors, retried: counted, no failsafe
    out = link.run(10_000_000)
    ss, hud = of(out, "SYS_STATUS"), of(out, "VFR_HUD")
    assert len(ss) == 10 and len(hud) == 10                        # 1 Hz
    s = ss[-1]
    press, motors = m2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, m2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    for bit in (press, motors, m2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL):
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_enabled & bit
        assert s.onboard_control_sensors_health & bit
    assert s.errors_count1 == 2 and s.errors_count2 == link.fw.get("GATE_REJECTED")
    assert s.errors_count4 == link.fw.get("BUS_FAILED_PERIODS") and s.errors_count3 == 0
    assert s.battery_remaining == -1 and s.voltage_battery == 65535
    assert s.load == 0   # the host port's time does not move inside a pass (the virtual board measures it)
    link.fw.take_log()
    depth_um, _, time_us, _ = link.fw.log
    for h in hud[-3:]:
        near = [d * 1e-6 for d, t in zip(depth_um, time_us) if h._t_us - 200_000 <= t <= h._t_us]
        assert near and min(near) - 3e-3 <= -h.alt <= max(near) + 3e-3   # alt = -depth
    link.ask(cmd(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    s = of(link.run(1_100_000), "SYS_STATUS")[-1]
    assert not s.onboard_control_sensors_enabled & motors and s.onboard_control_sensors_present & motors


def test_autopilot_version_protocol_version_ping_timesync(link):
    for request in (cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                    cmd(m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)):
        out = link.ask(request)
        assert [a.result for a in of(out, "COMMAND_ACK")] == [m2.MAV_RESULT_ACCEPTED]
        (v,) = of(out, "AUTOPILOT_VERSION")
        assert v.capabilities == (m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT |
                                  m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        major, minor, patch = (int(x) for x in metadata.version("abc-depth").split(".")[:3])
        assert v.flight_sw_version == (major << 24 | minor << 16 | patch << 8 | m2.FIRMWARE_VERSION_TYPE_DEV)
        assert bytes(v.uid2[:12]) == b"ABCDEPTHHOST" and v.uid == int.from_bytes(b"ABCDEPTH", "little")
    # PROTOCOL_VERSION (300): not in pymavlink's common.xml, so checked as bytes: CRC with the CRC_EXTRA of
    # its definition computed here by the MAVLink rule
    crc = x25crc(b"PROTOCOL_VERSION ")
    for t, n, k in (("uint16_t", "version", 0), ("uint16_t", "min_version", 0), ("uint16_t", "max_version", 0),
                    ("uint8_t", "spec_version_hash", 8), ("uint8_t", "library_version_hash", 8)):
        crc.accumulate_str(t + " ")
        crc.accumulate_str(n + " ")
        if k:
            crc.accumulate([k])
    extra = (crc.crc & 0xFF) ^ (crc.crc >> 8)
    for request in (cmd(m2.MAV_CMD_REQUEST_MESSAGE, 300), cmd(m2.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)):
        link.raw = b""
        out = link.ask(request)
        assert [a.result for a in of(out, "COMMAND_ACK")] == [m2.MAV_RESULT_ACCEPTED]
        i = next(i for i in range(len(link.raw) - 12) if link.raw[i] == 0xFD and
                 int.from_bytes(link.raw[i + 7:i + 10], "little") == 300)
        n = link.raw[i + 1]
        frame = link.raw[i:i + 10 + n + 2]
        c = x25crc(frame[1:10 + n])
        c.accumulate([extra])
        assert struct.unpack("<H", frame[10 + n:12 + n])[0] == c.crc
        assert struct.unpack("<HHH", frame[10:10 + n].ljust(6, b"\0")[:6]) == (200, 200, 200)   # zeros trimmed
    out = link.ask(m2.MAVLink_ping_message(123456, 7, 0, 0))
    (p,) = of(out, "PING")
    assert (p.time_usec, p.seq, p.target_system, p.target_component) == (123456, 7, 255, 190)
    out = link.ask(m2.MAVLink_timesync_message(0, 987654321))
    (s,) = of(out, "TIMESYNC")
    assert s.ts1 == 987654321 and abs(s.tc1 - link.fw.t_us * 1000) < 400_000_000


def test_every_command_is_acked(link):
    for c in (m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_CMD_PREFLIGHT_CALIBRATION, m2.MAV_CMD_SET_MESSAGE_INTERVAL,
              m2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 31000):
        out = link.ask(cmd(c, 1))
        assert [(a.command, a.result) for a in of(out, "COMMAND_ACK")] == [(c, m2.MAV_RESULT_UNSUPPORTED)]
    out = link.ask(cmd(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_GPS_RAW_INT))
    assert [a.result for a in of(out, "COMMAND_ACK")] == [m2.MAV_RESULT_UNSUPPORTED]
    # COMMAND_INT: the same commands, acked too
    out = link.ask(m2.MAVLink_command_int_message(1, 1, 0, m2.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert [(a.command, a.result) for a in of(out, "COMMAND_ACK")] == [(192, m2.MAV_RESULT_UNSUPPORTED)]
    out = link.ask(m2.MAVLink_command_int_message(1, 1, 0, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert [(a.command, a.result) for a in of(out, "COMMAND_ACK")] == [(400, m2.MAV_RESULT_ACCEPTED)]
    assert link.fw.telem("ARMED") == 0
    for mission_type in (0, 1, 2):   # missions, fences, rally points: none
        out = link.ask(m2.MAVLink_mission_request_list_message(1, 1, mission_type))
        (mc,) = of(out, "MISSION_COUNT")
        assert (mc.count, mc.mission_type, mc.target_system) == (0, mission_type, 255)


def param_values(msgs):
    return {m.param_id: m for m in of(msgs, "PARAM_VALUE")}


def tunables(prof):
    """The controller's tunable gains ([tunable] of the profile, through the tunable-gains API)."""
    return tuple(getattr(prof, "tunable", ()) or ())


def test_parameter_list_read_and_set(link):
    prof = load_profile()
    n = link.fw.lib.host_param_count()
    assert n == tm.n_params(prof) == len(PARAMS) + len(tunables(prof))
    t0 = link.fw.t_us
    out = link.ask(m2.MAVLink_param_request_list_message(1, 1), 12_000_000)
    got = of(out, "PARAM_VALUE")
    assert sorted(m.param_index for m in got) == list(range(n)) and {m.param_count for m in got} == {n}
    b = tm.budget(prof)
    t_last = max(m._t_us for m in got) - t0
    assert t_last <= tm.PARAM_DOWNLOAD_MAX_S * 1e6    # every parameter within 10 s
    # paced to what the periodic set leaves: the download takes at least its bytes / that share
    assert t_last >= 0.8 * (n - 2) * b["param_frame_bytes"] / b["param_bytes_per_s"] * 1e6
    # the telemetry kept its rate meanwhile
    st = [m for m in of(out, "DEBUG_FLOAT_ARRAY") if m._t_us <= t0 + t_last]
    assert len(st) >= int(t_last / 1e6) - 1
    vals = {q["param"].name: q["default"] for q in params_values(prof)}
    vals.update({t.param: t.default for t in tunables(prof)})
    assert {m.param_id: m.param_value for m in got} == pytest.approx(vals, rel=1e-6)
    assert [m.param_id for m in sorted(got, key=lambda m: m.param_index)] == \
        [q.name for q in PARAMS] + [t.param for t in tunables(prof)]
    assert all(m.param_type == m2.MAV_PARAM_TYPE_REAL32 for m in got)
    # read by id and by index
    out = link.ask(m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1), 1_000_000)
    assert param_values(out)["GATE_NOISE_M"].param_index == 7
    out = link.ask(m2.MAVLink_param_request_read_message(1, 1, b"", 3), 1_000_000)
    assert list(param_values(out)) == ["TELEM_RATE_HZ"]
    # set: answered with the new value, in effect at once
    out = link.ask(m2.MAVLink_param_set_message(1, 1, b"TELEM_RATE_HZ", 0.5, 9))
    assert param_values(out)["TELEM_RATE_HZ"].param_value == 0.5 and link.fw.get("TELEM_PERIOD_US") == 2_000_000
    st = of(link.run(10_000_000), "DEBUG_FLOAT_ARRAY")
    assert len(st) == 5                                    # 0.5 Hz now
    out = link.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.003, 9))
    assert param_values(out)["GATE_NOISE_M"].param_value == pytest.approx(0.003) and link.fw.get("GATE_NOISE_UM") == 3000
    # refused: answered with the value in force, nothing changes
    hi = tm.rate_max(prof)
    for pid, v in ((b"TELEM_RATE_HZ", hi + 0.05), (b"GATE_NOISE_M", 5.0), (b"GATE_NOISE_M", float("nan")),
                   (b"GATE_REJECT_MAX", 2.5), (b"SYSID_MYGCS", 1.0), (b"SP_MIN_M", 5.5), (b"SP_MAX_M", -1.0)):
        before = link.fw.lib.host_param_get(next(i for i, q in enumerate(PARAMS) if q.name == pid.decode()))
        out = link.ask(m2.MAVLink_param_set_message(1, 1, pid, v, 9))
        assert param_values(out)[pid.decode()].param_value == pytest.approx(before), pid
    assert link.fw.get("TELEM_PERIOD_US") == 2_000_000 and link.fw.get("GATE_NOISE_UM") == 3000
    # the set-point limits take effect at once on the uplink
    link.ask(m2.MAVLink_param_set_message(1, 1, b"SP_MAX_M", 0.8, 9))
    sp = m2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b0000110111111011, 0, 0, 0.9, 0, 0, 0, 0, 0, 0, 0, 0)
    out = link.ask(sp)
    assert [a.result for a in of(out, "COMMAND_ACK")] == [m2.MAV_RESULT_DENIED]


def test_contract_defaults_are_the_settings():
    """A parameter's profile value lands on the firmware setting it replaces at run time (same C value)."""
    for name in ("paper", "pid", "robust"):
        prof = load_profile(name)
        settings = {s.name: v for s, v in settings_values(prof)}
        for q in params_values(prof):
            p = q["param"]
            assert q["lo"] <= q["default"] <= q["hi"]
            if p.setting:
                c = round(1e6 / q["default"]) if p.conv == "period_us" else round(q["default"] * p.scale)
                assert c == settings[p.setting], p.name


def test_budget_counts_every_stream_and_the_download():
    prof = load_profile()
    b, s = tm.budget(prof), tm.budget(prof, signed=True)
    sizes = tm.frame_sizes_pymavlink()
    assert {k: v for k, v in tm.frame_sizes().items()} == sizes   # the data agrees with pymavlink's packing
    assert set(tm.STREAMS) <= set(b["messages"]) and "SYS_STATUS" in b["messages"] and "VFR_HUD" in b["messages"]
    total = sum(sizes[k] * (a + r * prof.telemetry["rate_hz"]) for k, (a, r) in tm.STREAMS.items())
    assert b["total_bytes_per_s"] == pytest.approx(total)
    assert b["total_bytes_per_s"] <= 0.8 * 300 and b["param_download_s"] <= 10.0
    assert s["total_bytes_per_s"] == pytest.approx(total + 13 * sum(a + r for a, r in tm.STREAMS.values()))
    # the highest telemetry rate keeps both limits, a little more breaks one
    r = tm.rate_max(prof)
    for rate in (r, r + 0.02):
        bb = tm.budget(prof, rate_hz=rate)
        ok = bb["total_bytes_per_s"] <= 0.8 * bb["limit_bytes_per_s"] and bb["param_download_s"] <= 10.0
        assert ok == (rate == r)


def read_all(lk, us=12_000_000):
    return {m.param_id: m.param_value for m in of(lk.ask(m2.MAVLink_param_request_list_message(1, 1), us), "PARAM_VALUE")}


def texts(msgs):
    return [m.text for m in of(msgs, "STATUSTEXT")]


# a change inside this window after a record waits for the window's end (params.h, write coalescing)
WINDOW_US = 1_000_000 * int(next(ln.split()[2].rstrip("u") for ln in (firmware_dir() / "app/params.h").read_text()
                                 .splitlines() if ln.startswith("#define PARAMS_WRITE_MIN_S ")))


def test_parameters_survive_a_power_cycle(tmp_path):
    f = tmp_path / "params.bin"
    lk = Link(param_file=f)
    lk.run(4_000_000)
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.004, 9))
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"ARMING_S", 2.0, 9))   # held by the write window ...
    lk.run(WINDOW_US)                                                   # ... and written at its end
    lk.fw.power_cycle()
    out = lk.run(1_500_000)
    assert lk.fw.get("GATE_NOISE_UM") == 4000 and lk.fw.get("ARMING_US") == 2_000_000
    assert not any("params" in t for t in texts(out))
    assert read_all(lk)["GATE_NOISE_M"] == pytest.approx(0.004)
    # the file is the log: one record per change here (sequence 1, 2), CRC-32 as zlib's
    data = f.read_bytes()
    n = lk.fw.lib.host_param_count()
    size = 4 * (3 + n + 1)
    for k in (0, 1):
        rec = data[k * size:(k + 1) * size]
        magic, seq, count = struct.unpack("<3I", rec[:12])
        assert magic >> 16 == 0xA5C0 and seq == k + 1 and count == n
        assert struct.unpack("<I", rec[-4:])[0] == zlib.crc32(rec[:-4])
    assert data[2 * size:2 * size + 4] == b"\xff" * 4


def test_a_damaged_sector_falls_back_to_the_profile_and_says_so(tmp_path):
    f = tmp_path / "params.bin"
    lk = Link(param_file=f)
    lk.run(4_000_000)
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.004, 9))
    data = bytearray(f.read_bytes())
    data[20] ^= 0x10                          # one bit of the stored values
    f.write_bytes(bytes(data))
    lk.fw.power_cycle()
    out = lk.run(2_000_000)
    assert lk.fw.get("GATE_NOISE_UM") == 2000   # the profile's
    assert "ABC: params: bad CRC in flash, profile values" in texts(out)
    assert lk.fw.lib.host_param_stat(lk.fw.lib.PARAMS_STAT_ORIGIN) == lk.fw.lib.PARAMS_FALLBACK_CRC


@pytest.mark.parametrize("cut", [0, 1, 3, 8, 12])
def test_a_write_cut_short_keeps_the_previous_values(tmp_path, cut):
    f = tmp_path / "params.bin"
    lk = Link(param_file=f)
    lk.run(4_000_000)
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.004, 9))
    lk.run(WINDOW_US)                          # the next change is written at once
    lk.fw.lib.host_param_cut_after(cut)        # the power goes after `cut` words of the next record
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.006, 9))
    lk.fw.power_cycle()
    lk.run(1_000_000)
    assert lk.fw.get("GATE_NOISE_UM") == 4000
    lk.ask(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.007, 9))   # and it goes on writing
    lk.fw.power_cycle()
    lk.run(1_000_000)
    assert lk.fw.get("GATE_NOISE_UM") == 7000


def test_the_log_rolls_over_and_waits_for_a_neutral_thruster_to_erase(tmp_path):
    """Both sectors full of good records (sector 1 the newer): the next change needs sector 0 erased, which waits
    while the thruster runs (the value in force at once all the same), and happens in MANUAL."""
    prof, f = load_profile(), tmp_path / "params.bin"
    n = len(PARAMS) + len(tunables(prof))
    layout = (params_layout() ^ ((n - len(PARAMS)) << 8)) & 0xFFFF
    defaults = [q.default_in(prof) for q in PARAMS] + [t.default for t in tunables(prof)]
    i = next(i for i, q in enumerate(PARAMS) if q.name == "GATE_NOISE_M")
    words, sector = 3 + n + 1, 16384
    per_sector = sector // (4 * words)
    data = bytearray(b"\xff" * (2 * sector))
    for s_ in (0, 1):
        for k in range(per_sector):
            vals = list(defaults)
            vals[i] = 0.001 + 1e-5 * (s_ * per_sector + k)
            body = struct.pack("<3I", 0xA5C00000 | layout, s_ * per_sector + k + 1, n) + struct.pack(f"<{n}f", *vals)
            data[s_ * sector + k * 4 * words:s_ * sector + (k + 1) * 4 * words] = body + struct.pack("<I", zlib.crc32(body))
    f.write_bytes(bytes(data))
    lk = Link(param_file=f)
    lk.run(4_000_000)
    lib = lk.fw.lib
    erases = lambda: lib.host_param_stat(100) - e0   # noqa: E731  (the host port's erase counter is per process)
    e0 = lib.host_param_stat(100)
    assert lk.fw.get("GATE_NOISE_UM") == round(1e6 * (0.001 + 1e-5 * (2 * per_sector - 1)))   # the newest record
    assert lib.host_param_set(i, 0.0043) == 0  # sector 0 must be erased first: not while the thruster runs
    lk.run(WINDOW_US + 100_000)                # however long it waits
    assert lib.host_param_stat(lib.PARAMS_STAT_PENDING) == 1 and erases() == 0
    assert lk.fw.get("GATE_NOISE_UM") == 4300    # in force at once all the same
    lk.ask(cmd(m2.MAV_CMD_DO_SET_MODE, 1, 19), 100_000)   # MANUAL: thruster neutral, the erase may stall
    assert lib.host_param_stat(lib.PARAMS_STAT_PENDING) == 0 and erases() == 1
    raw = f.read_bytes()
    assert struct.unpack("<3I", raw[:12]) == (0xA5C00000 | layout, 2 * per_sector + 1, n)
    assert raw[4 * words:sector] == b"\xff" * (sector - 4 * words)
    lk.fw.power_cycle()
    lk.run(1_000_000)
    assert lk.fw.get("GATE_NOISE_UM") == 4300


def test_signing_pacing_uses_signed_frames():
    prof = load_profile()
    s = tm.budget(prof, signed=True)
    assert s["param_frame_bytes"] == tm.frame_sizes()["PARAM_VALUE"] + 13
    assert tm.rate_max(prof, signed=True) < tm.rate_max(prof)
    assert math.isfinite(s["param_download_s"])


def test_tunable_gains_are_parameters_stored_and_reapplied(tmp_path):
    prof = load_profile()
    tun = tunables(prof)
    if not tun:
        pytest.skip("this controller has no tunable gains (profile without [tunable])")
    lk = Link(param_file=tmp_path / "params.bin")
    lk.run(4_000_000)
    vals = read_all(lk)
    for t in tun:
        assert vals[t.param] == pytest.approx(t.default, rel=1e-6)
    t = tun[0]
    i = len(PARAMS)
    v = (t.default + t.hi) / 2
    out = lk.ask(m2.MAVLink_param_set_message(1, 1, t.param.encode(), v, 9))
    assert param_values(out)[t.param].param_value == pytest.approx(v, rel=1e-6)
    assert lk.fw.lib.host_param_get(i) == pytest.approx(v, rel=1e-6)      # the controller's value in force
    for bad in (t.hi * 1.5 + 1.0, t.lo * 0.5 - 1.0, float("nan"), float("inf")):
        out = lk.ask(m2.MAVLink_param_set_message(1, 1, t.param.encode(), bad, 9))
        assert param_values(out)[t.param].param_value == pytest.approx(v, rel=1e-6)   # refused: the old value
    lk.fw.power_cycle()                                     # abc_init puts the defaults back; the stored value returns
    lk.run(1_000_000)
    assert lk.fw.lib.host_param_get(i) == pytest.approx(v, rel=1e-6)


def rise_s(value=None, name=None):
    """Time from a 0.5 -> 0.8 m set-point step to 90 % of it, from the depth in the ABCSTATE telemetry."""
    lk = Link()
    lk.run(10_000_000)
    if value is not None:
        out = lk.ask(m2.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
        assert param_values(out)[name].param_value == pytest.approx(value, rel=1e-6)
    sp = m2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b0000110111111011, 0, 0, 0.8, 0, 0, 0, 0, 0,
                                                          0, 0, 0)
    t0 = lk.fw.t_us * 1e-6
    st = of(lk.ask(sp, 30_000_000), "DEBUG_FLOAT_ARRAY")
    return next(m.time_usec * 1e-6 - t0 for m in st if m.time_usec * 1e-6 > t0 and m.data[0] >= 0.5 + 0.9 * 0.3)


def test_a_larger_lambda_rises_faster_in_the_telemetry():
    lam = next((t for t in tunables(load_profile()) if t.key == "lambda"), None)
    if lam is None:
        pytest.skip("this controller has no tunable lambda")
    slow, fast = rise_s(), rise_s(lam.hi, lam.param)
    assert fast < slow - 2.0, (slow, fast)   # measured: 15.5 s at the profile's 0.6, 11.2 s at 1.2
