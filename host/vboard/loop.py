"""The flashed ELF in the loop: plant <-> TIM3 PWM and MS5837 on I2C1; host-port comparison; MAVLink bridge.

Plant coupling: the thruster command is the pulse TIM3 CH1 makes (the active CCR1 after the
preload/update semantics: a new width starts with the next 20 ms frame); no pulses (timer or
pin not set up, e.g. right after a reset) count as neutral, as an ESC that loses its signal
stops. The plant is advanced piecewise between the instants the pulse changes, and up to the
moment the MS5837 model starts a D1 conversion, whose pressure is then the plant's measured
depth (its noise and resolution) as in host/firmware_sim.py.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from host.plant import Plant
from host.sim import Run, setpoint_at

from .board import DEFAULT_ELF, G, VirtualBoard
from .elf import VBoardError


@dataclass
class Step:
    """One controller step as the image ran it (from the abc_step call: its inputs; CCR1: its output)."""

    t_us: float
    depth_um: int
    setpoint_um: int
    pressure_pa: int
    pwm_us: int | None = None


class ElfLoop:
    """The ELF on the virtual board with the plant behind its pins."""

    def __init__(self, profile, plant_params, z0: float, elf: str | Path = DEFAULT_ELF, temp_centi_c: int = 1500,
                 board_args: dict | None = None):
        self.p = profile
        self.plant = Plant(plant_params, z0=z0)
        self.neutral = profile.neutral_us
        self.rho = profile.sensor["fluid_density_kg_m3"]
        self.p_surf = profile.sensor["surface_pressure_pa"]
        self.temp = temp_centi_c
        self.board = VirtualBoard(elf, water=self._water, sensor_model=profile.sensor["model"], **(board_args or {}))
        self.tim3 = self.board.tim[3]
        self._t_plant_ps = 0
        self._ti = 0
        self._out = None
        self.steps: list[Step] = []
        self._await_pwm = False
        im, m = self.board.image, self.board.m
        self._app = im.sym("g_app")
        self._off = im.struct_offsets("app")
        m.add_code_hook(im.func_range("abc_step")[0], self._on_step)
        self.tim3.on_ccr1.append(self._on_ccr1)

    # ---- plant ---------------------------------------------------------------------------------
    def _u_of(self, out) -> float:
        return 0.0 if out is None else out[1] - self.neutral

    def advance_plant(self, t_ps: int | None = None) -> None:
        t_ps = self.board.m.now_ps() if t_ps is None else t_ps
        self.tim3.sync(t_ps)
        tr = self.tim3.trace
        while self._ti < len(tr) and tr[self._ti][0] <= t_ps:
            t_chg, out = tr[self._ti]
            if t_chg > self._t_plant_ps:
                self.plant.advance(self._u_of(self._out), (t_chg - self._t_plant_ps) * 1e-12)
                self._t_plant_ps = t_chg
            self._out = out
            self._ti += 1
        if t_ps > self._t_plant_ps:
            self.plant.advance(self._u_of(self._out), (t_ps - self._t_plant_ps) * 1e-12)
            self._t_plant_ps = t_ps

    def _water(self):
        self.advance_plant()
        return self.p_surf + self.rho * G * self.plant.measure(), self.temp

    def pwm_now(self) -> float:
        self.tim3.sync()
        out = self.tim3.output()
        return self.neutral if out is None else out[1]

    # ---- the image's own view --------------------------------------------------------------------
    def _on_step(self):
        """abc_step(st, depth_um, setpoint_um) is being called: r1, r2 are its inputs (AAPCS)."""
        m, A = self.board.m, self.board.m.A

        def s32(v):
            return v - (1 << 32) if v >> 31 else v

        self.steps.append(Step(m.now_ps() / 1e6, s32(m.uc.reg_read(A.UC_ARM_REG_R1)),
                               s32(m.uc.reg_read(A.UC_ARM_REG_R2)),
                               m.read_i32(self._app + self._off["pressure_pa"])))
        self._await_pwm = True

    def _on_ccr1(self, value):
        if self._await_pwm:
            self.steps[-1].pwm_us = value
            self._await_pwm = False

    def field(self, name):
        return self.board.app_field(name)

    def ctl_signal(self, name: str) -> float:
        """A controller state field as a number: 0 for a field the law does not have (as the host
        port's accessors), the float32 value for the f32 variant, the raw Q integer otherwise."""
        import struct

        from codegen.variants import variant_for

        try:
            v = self.board.app_field(f"ctl.{name}")
        except KeyError:
            return 0.0
        if variant_for(self.p).sig_ctype == "float":
            return struct.unpack("<f", struct.pack("<I", v & 0xFFFFFFFF))[0]
        return float(v)

    def boot(self, max_us: float = 300_000.0) -> None:
        """Run until the image's superloop has started: its app_init has then set g_app (a set-point
        written earlier would be overwritten by the profile's initial one)."""
        t = self.board.t_us
        while self.board.t_main is None:
            if t >= max_us:
                raise VBoardError(f"the image did not reach its superloop within {max_us / 1000:g} ms")
            t += 500.0
            self.run_until_us(t)

    def set_setpoint(self, z_m: float) -> None:
        """The set-point, written into g_app as a debugger would (the image's app_set_setpoint clamp is not run)."""
        self.board.set_app_field("setpoint_um", int(round(z_m * 1e6)))

    def run_until_us(self, t_us: float) -> None:
        self.board.run_us(t_us)
        self.advance_plant()


def simulate_elf(profile, plant, z0: float, schedule, duration: float, warmup: float = 0.0,
                 elf: str | Path = DEFAULT_ELF, progress=None) -> Run:
    """The same closed loop and rows as host.firmware_sim.simulate_firmware, through the flashed image."""
    lp = ElfLoop(profile, plant, z0, elf)
    arm_us = profile.firmware["arming_s"] * 1e6
    t0_us = arm_us + warmup * 1e6
    lp.boot()                                # g_app is initialised by the image's main (app_init)
    lp.set_setpoint(z0)
    lp.run_until_us(t0_us)
    period_us = 1e6 / profile.rate_hz
    n = int(round(duration * profile.rate_hz))
    rows = {k: np.empty(n) for k in ("t", "z", "zm", "zd", "pwm", "mode", "s", "se", "dm")}
    for k in range(n):
        t_rel = k * period_us
        zd = setpoint_at(schedule, t_rel * 1e-6)
        lp.set_setpoint(zd)
        lp.run_until_us(t0_us + t_rel + period_us)
        rows["t"][k], rows["z"][k] = t_rel * 1e-6, lp.plant.z
        rows["zm"][k], rows["zd"][k] = lp.field("depth_um") * 1e-6, zd
        rows["pwm"][k], rows["mode"][k] = lp.pwm_now(), lp.field("mode")
        rows["s"][k], rows["se"][k], rows["dm"][k] = lp.ctl_signal("s"), lp.ctl_signal("s_eps"), lp.ctl_signal("dm")
        if progress is not None and k % 100 == 0:
            progress(k / n)
    u = rows["pwm"] - profile.neutral_us
    run = Run(rows["t"], rows["z"], rows["zm"], rows["zd"], rows["zd"], u, rows["pwm"], rows["s"], rows["se"],
              np.zeros(n), rows["dm"], meta={"controller": "elf", "z0": z0, "profile": profile.name,
                                             "plant": plant.name, "dt": 1.0 / profile.rate_hz,
                                             "elf": str(Path(elf).name)})
    run.loop = lp
    return run


def replay_on_host_port(profile, plant, z0: float, steps: list[Step], temp_centi_c: int = 1500):
    """The host-port firmware (host/firmware_sim.py) fed the pressures and set-points the image's steps saw.

    Each D1 conversion the host port commands before its step j answers with the pressure the
    image's step j used (whichever conversion it came from), and the set-point before step j is
    the image's. Both run the same C above the HAL, so step for step the (depth in, PWM out)
    pairs must be equal; the sample timing of the two time bases does not enter.
    Returns the host port's per-step log [(depth_um, pwm_us), ...]."""
    from host.firmware_sim import FirmwareSim

    fw = FirmwareSim(profile, plant, z0, temp_centi_c=temp_centi_c)
    n = len(steps)
    arm_us = profile.firmware["arming_s"] * 1e6
    flip = [0]

    def water():
        j = min(fw.get("CONTROL_STEPS"), n - 1)
        if j == 0 and fw.t_us < arm_us - 100_000:
            # the arming time, long before step 0: readings that differ (the driver takes 50 equal
            # ones in a row for a stuck sensor), close to step 0's
            flip[0] ^= 1
            return float(steps[0].pressure_pa) + (20.0 if flip[0] else -20.0), temp_centi_c
        return float(steps[j].pressure_pa), temp_centi_c

    fw.sensor.water = water
    fw.lib.host_set_setpoint(steps[0].setpoint_um)

    def on_pass(f):
        j = f.get("CONTROL_STEPS")
        if j < n:
            f.lib.host_set_setpoint(steps[j].setpoint_um)

    t = 0
    while fw.get("CONTROL_STEPS") < n:
        t += 1_000_000
        fw.run_until(t, on_pass=on_pass)
        fw.take_log()
        if t > steps[-1].t_us + 60e6:
            break
    depth, pwm = fw.log[0], fw.log[1]
    return list(zip(depth[:n], pwm[:n]))


def compare_steps(steps: list[Step], host_log) -> dict:
    """Step-for-step comparison of the image's (depth in, PWM out) with the host port's."""
    first = None
    mism = 0
    for k, (s, (d, p)) in enumerate(zip(steps, host_log)):
        if s.depth_um != d or s.pwm_us != p:
            mism += 1
            if first is None:
                first = {"step": k, "elf": (s.depth_um, s.pwm_us), "host_port": (d, p)}
    return {"steps": min(len(steps), len(host_log)), "elf_steps": len(steps), "host_steps": len(host_log),
            "mismatches": mism, "first_mismatch": first}


def telem_counters(board: VirtualBoard) -> dict:
    im = board.image
    base, off = im.sym("g_telem"), im.struct_offsets("telem_t")
    return {k: board.m.read_u32(base + off[k]) for k in ("frames_sent", "rx_frames", "rx_refused", "acks_sent",
                                                         "bytes_dropped")}


def run_vehicle_elf(profile, plant, port, z0: float, schedule, duration: float | None, speed: float = 1.0,
                    elf: str | Path = DEFAULT_ELF, chunk_us: float = 10_000.0, out_csv: str | None = None,
                    param_file: str | Path | None = None) -> dict:
    """`abcdepth vehicle --board elf`: the image's USART1 bytes to `port`, the port's bytes to its RX; the
    parameter sectors of its flash in `param_file` (none: erased, forgotten at exit)."""
    lp = ElfLoop(profile, plant, z0, elf, board_args={"param_file": param_file})
    lp.boot()
    t_wall0 = time.monotonic()
    csv = open(out_csv, "w", buffering=1) if out_csv else None
    try:
        sent, received = _bridge(lp, port, schedule, duration, speed, chunk_us, csv, t_wall0)
    finally:                    # Ctrl-C is the normal way to stop it: the CSV is closed whole
        if csv:
            csv.close()
    c = telem_counters(lp.board)
    return {"bytes_sent": sent, "bytes_received": received, "frames_sent": c["frames_sent"],
            "uplink_frames": c["rx_frames"], "refused": c["rx_refused"], "acks": c["acks_sent"],
            "board_resets": lp.board.m.resets}


def _bridge(lp, port, schedule, duration, speed, chunk_us, csv, t_wall0):
    """Run the image chunk by chunk in (scaled) real time, its USART1 bridged to `port`."""
    usart = lp.board.usart
    last_sched, sent, received, t = None, 0, 0, float(lp.board.t_us)
    if csv:
        csv.write("time_s,depth_true_m,depth_meas_m,setpoint_m,pwm_us,mode\n")
    logged = 0
    while duration is None or t < duration * 1e6:
        sp = setpoint_at(schedule, t * 1e-6)
        if sp != last_sched:
            lp.set_setpoint(sp)
            last_sched = sp
        t += chunk_us
        lp.run_until_us(t)
        if len(usart.tx_bytes) > sent:
            port.write(bytes(usart.tx_bytes[sent:]))
            sent = len(usart.tx_bytes)
        data = port.read()
        if data:
            usart.give(data)
            received += len(data)
        if csv:
            for st in lp.steps[logged:]:
                csv.write(f"{st.t_us * 1e-6:.6f},{lp.plant.z:.6f},{st.depth_um * 1e-6:.6f},{st.setpoint_um * 1e-6:.6f},"
                          f"{st.pwm_us if st.pwm_us is not None else ''},{lp.field('mode')}\n")
            logged = len(lp.steps)
        lag = t * 1e-6 / speed - (time.monotonic() - t_wall0)
        if lag > 0:
            time.sleep(lag)
    return sent, received


def parse_mavlink(data: bytes) -> list:
    """The MAVLink 2 frames in `data` (pymavlink, byte by byte); raises ValueError on a bad frame."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None)
    out = []
    for i in range(len(data)):
        m = mav.parse_char(data[i:i + 1])
        if m is not None:
            out.append(m)
    if mav.total_receive_errors:
        raise ValueError(f"{mav.total_receive_errors} bad MAVLink frames")
    return out


def require_elf(path) -> Path:
    """The image to run (default: make firmware's), and the extra the virtual board needs."""
    from codegen.errors import require_extra

    require_extra("pil", "unicorn", "elftools", what="the virtual board")
    p = Path(path) if path else DEFAULT_ELF
    if not p.is_file():
        raise VBoardError(f"{p}: no firmware image; run make firmware")
    return p
