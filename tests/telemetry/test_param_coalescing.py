"""Issue 25, finding 5: parameter writes coalesced. A PARAM_SET flood (or a tuning script) writes at most one
record per PARAMS_WRITE_MIN_S, the changes in between held in RAM and counted (STATUSTEXT "ABC: params: held H
writes W"), and the last value is in flash after the window or at the disarm (docs/telemetry.md, "Parameter
storage"). The firmware's host build, pymavlink as the ground station at the 9600-baud line rate."""
import re

import pytest
from pymavlink.dialects.v20 import common as m2

from codegen.contract import PARAMS
from codegen.profile import load_profile
from codegen.resources import firmware_dir
from host.firmware_sim import FirmwareSim
from host.plant import load_plant


def c_define(rel: str, name: str) -> int:
    m = re.search(rf"#define {name} (\d+)u", (firmware_dir() / rel).read_text())
    assert m, name
    return int(m.group(1))


WINDOW_US = c_define("app/params.h", "PARAMS_WRITE_MIN_S") * 1_000_000
IDLE_MIN_US = c_define("app/params.h", "PARAMS_WRITE_IDLE_MIN_MS") * 1_000
LINE_BPS = load_profile().telemetry["baud"] / 10          # 8N1: 10 bits a byte
IX = next(i for i, q in enumerate(PARAMS) if q.name == "GATE_NOISE_M")


class Station:
    """The host build with a ground station (system 255) on its UART; every write's time recorded."""

    def __init__(self, pfile):
        self.fw = FirmwareSim(load_profile(), load_plant(), z0=0.5, param_file=pfile)
        self.gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = m2.MAVLink(None)
        self.rx.robust_parsing = True
        self.buf = self.fw.ffi.new("uint8_t[]", 4096)
        self.msgs, self.write_times = [], []
        self._writes = 0
        self.fw.on_pass = self._pass

    def _pass(self, fw):
        w = fw.lib.host_param_stat(fw.lib.PARAMS_STAT_WRITES)
        if w != self._writes:
            self.write_times += [fw.t_us] * (w - self._writes)
            self._writes = w
        n = fw.lib.host_uart_take(self.buf, 4096)
        if n:
            self.msgs += [m for m in self.rx.parse_buffer(bytes(self.fw.ffi.buffer(self.buf, n))) or []]

    def send(self, msg):
        """One frame at the line rate: the time it takes on the 9600-baud radio passes after it."""
        raw = msg.pack(self.gcs)
        self.fw.lib.host_uart_give(raw, len(raw))
        self.fw.run_until(self.fw.t_us + int(len(raw) / LINE_BPS * 1e6) + 1)

    def noise_set(self, value):
        self.send(m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", value, m2.MAV_PARAM_TYPE_REAL32))

    def stat(self, name):
        return self.fw.lib.host_param_stat(getattr(self.fw.lib, "PARAMS_STAT_" + name))

    def reboot(self):
        self.fw.power_cycle()
        self._writes = 0
        self.fw.run_until(self.fw.t_us + 1_000_000)


def flood_values(n):
    return [0.003 + 0.0005 * (k % 2) + 1e-6 * k for k in range(n)]   # alternating, each one new


def test_a_param_set_flood_writes_at_most_one_record_per_window_and_the_last_value_survives(tmp_path):
    st = Station(tmp_path / "params.bin")
    st.fw.run_until(4_000_000)                             # armed, depth control: the thruster runs
    assert st.fw.get("MODE") == 1
    t0, vals = st.fw.t_us, flood_values(1600)              # about 60 s of PARAM_SETs at the line rate
    for v in vals:
        st.noise_set(v)
    span_us = st.fw.t_us - t0
    assert span_us > 5 * WINDOW_US
    assert st.fw.get("GATE_NOISE_UM") == round(vals[-1] * 1e6)    # each one in force at once
    # records: the first change at once, then one per window at most
    writes = list(st.write_times)
    assert 1 <= len(writes) <= span_us // WINDOW_US + 1
    assert all(b - a >= WINDOW_US for a, b in zip(writes, writes[1:]))
    # only the first set found no record in the last window; every later one was held (each window's record
    # holds the newest of them), and the newest waits
    assert st.stat("COALESCED") == len(vals) - 1 and st.stat("DIRTY") == 1
    held = [m.text for m in st.msgs if m.get_type() == "STATUSTEXT" and m.text.startswith("ABC: params: held")]
    assert held and re.fullmatch(r"ABC: params: held (\d+) writes (\d+)", held[-1])
    h, w = map(int, re.fullmatch(r"ABC: params: held (\d+) writes (\d+)", held[-1]).groups())
    assert 0 < h <= st.stat("COALESCED") and 0 < w <= len(writes)
    # the window after the flood's last set: its value goes into flash, and comes back after a power cycle
    st.fw.run_until(max(writes[-1], st.fw.t_us) + WINDOW_US + 2_000)
    assert st.stat("DIRTY") == 0 and len(st.write_times) == len(writes) + 1
    assert st.write_times[-1] - writes[-1] >= WINDOW_US
    answers = [m.param_value for m in st.msgs if m.get_type() == "PARAM_VALUE" and m.param_id == "GATE_NOISE_M"]
    assert answers[-1] == pytest.approx(vals[-1])          # answered (the paced stream, behind the flood)
    st.reboot()
    assert st.fw.get("GATE_NOISE_UM") == round(vals[-1] * 1e6)


def test_at_the_disarm_the_held_values_are_written_and_inside_the_window_a_power_cut_loses_only_them(tmp_path):
    st = Station(tmp_path / "params.bin")
    st.fw.run_until(4_000_000)
    st.noise_set(0.004)                                    # the first change: its record at once
    assert len(st.write_times) == 1
    st.noise_set(0.005)                                    # inside the window: held
    assert len(st.write_times) == 1 and st.stat("DIRTY") == 1
    st.fw.run_until(st.fw.t_us + 100_000)
    st.reboot()                                            # a power cut inside the window
    assert st.fw.get("GATE_NOISE_UM") == 4000              # the committed value, not the held one
    st.fw.run_until(4_000_000 + st.fw.t_us)
    st.noise_set(0.006)
    st.noise_set(0.007)                                    # held (armed, depth control)
    n = len(st.write_times)
    t_dis = st.fw.t_us
    st.send(m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    st.fw.run_until(st.fw.t_us + IDLE_MIN_US + 50_000)
    assert st.fw.telem("ARMED") == 0 and len(st.write_times) == n + 1
    assert st.write_times[-1] - t_dis < IDLE_MIN_US + 50_000 < WINDOW_US   # at the disarm, not the window's end
    st.reboot()
    assert st.fw.get("GATE_NOISE_UM") == 7000
