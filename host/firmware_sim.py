"""The whole firmware application on the host: app + MS5837 driver + generated controller + host port.

Built with gcc through cffi (keyed by the hash of every source and flag), it runs against
the Python plant; the MS5837 is played by host/ms5837_model.py over the host port's I2C
callbacks.  Time advances in superloop passes of `pass_us`; the plant is advanced between
events with the PWM the port outputs.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from codegen.contract import host_enum_cdef
from codegen.generate import render, write
from codegen.resources import firmware_dir
from codegen.profile import Profile

from .cbuild import BASE_FLAGS, SANITIZE, build_root, compile_cached
from .ms5837_model import MS5837Model
from .plant import Plant, PlantParams
from .sim import Run, Schedule, setpoint_at

FW = firmware_dir()
APP_SOURCES = ["app/app.c", "app/calib.c", "app/ms5837.c", "app/telemetry.c", "app/gcs.c", "app/param_proto.c",
               "app/params.c", "app/param_store.c", "app/abc_mavlink.c", "host/hal_host.c"]
HEADERS = ["app/app.h", "app/calib.h", "app/ms5837.h", "app/abc_bus.h", "app/telemetry.h", "app/abc_mavlink.h",
           "app/telem_link.h", "app/gcs.h", "app/gcs_link.h", "app/params.h", "app/param_store.h", "hal/abc_hal.h",
           "host/hal_host.h"]
G = 9.80665
CDEF = """
extern "Python+C" {
    int host_i2c_write(uint8_t addr7, const uint8_t *buf, size_t n);
    int host_i2c_read(uint8_t addr7, uint8_t *buf, size_t n);
}
void host_boot(uint32_t now_us);
void host_pass(uint32_t now_us);
void host_set_setpoint(int32_t setpoint_um);
void host_set_armed(int armed);
int32_t host_get(int what);
int32_t host_law_state(uint32_t k);
uint32_t host_law_n_states(void);
int32_t host_telem(int what);
uint32_t host_log_take(int32_t *depth_um, int32_t *pwm_us, uint32_t *time_us, int32_t *setpoint_um, uint32_t max);
uint32_t host_uart_take(uint8_t *buf, uint32_t max);
uint32_t host_uart_give(const uint8_t *buf, uint32_t n);
uint16_t abc_hal_pwm_write_us(uint16_t us);
uint32_t telem_count(int what);
int host_param_file(const char *path);
void host_param_cut_after(int32_t words);
void host_param_cut(int32_t kind, int32_t n, uint32_t seed);
int host_param_sector_bytes(uint32_t bytes);
uint32_t host_param_stat(int what);
int host_param_set(uint32_t idx, float value);
float host_param_get(uint32_t idx);
uint32_t host_param_count(void);
int host_param_ok(uint32_t idx);
""" + host_enum_cdef("host_get_id") + "\n" + host_enum_cdef("host_telem_id") + "\n" + \
    host_enum_cdef("telem_count_id", "app/telemetry.h") + "\n" + host_enum_cdef("params_stat_id", "app/params.h") + \
    "\n" + host_enum_cdef("params_origin", "app/params.h")


def build(profile: Profile, sanitize: str = "none", key: bytes | None = None):
    """Compile the application for the host; returns the imported cffi module.

    `key` (32 bytes) builds MAVLink signing in, as `make firmware SIGNING_KEY=...` does: the generated
    abc_signing_key.h goes into the build's own (cache) directory, nowhere else."""
    import cffi

    files = render(profile)
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(files[name].encode())
    for rel in APP_SOURCES + HEADERS:
        h.update((FW / rel).read_bytes())
    cflags, ldflags = SANITIZE[sanitize]
    h.update(" ".join(BASE_FLAGS + cflags).encode())
    from codegen.telemetry import RX_TABLE, generate_mavlink

    mav = generate_mavlink(build_root().parent / "mavlink")
    h.update(str(mav).encode() + (mav / ".pymavlink-version").read_bytes() + (mav / RX_TABLE).read_bytes())
    signing = []
    if key is not None:
        from .telemetry.signing import c_header

        h.update(b"signing key " + hashlib.sha256(key).digest())
        signing = ["-DABC_SIGNING"]
    modname = f"_abcfw_{h.hexdigest()[:16]}"

    def setup(src_dir: Path):
        write(files, src_dir)
        if key is not None:   # secret: mode 0600 in the build directory
            fd = os.open(src_dir / "abc_signing_key.h", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(c_header(key))
        ffi = cffi.FFI()
        ffi.cdef(CDEF)
        ffi.set_source(modname, '#include "hal_host.h"\n#include "abc_hal.h"\n#include "telemetry.h"\n#include "params.h"',
                       sources=[str(src_dir / "abc_controller.c")] + [str(FW / s) for s in APP_SOURCES],
                       include_dirs=[str(src_dir), str(FW / "app"), str(FW / "hal"), str(FW / "host")],
                       extra_compile_args=BASE_FLAGS + cflags + signing + ["-isystem", str(mav)],
                       extra_link_args=ldflags,
                       libraries=["m"])
        return ffi

    return compile_cached(modname, setup)


class FirmwareSim:
    """One firmware instance (the host port is a singleton in C: one FirmwareSim at a time)."""

    def __init__(self, profile: Profile, plant: PlantParams, z0: float, pass_us: int = 1000, sanitize: str = "none",
                 temp_centi_c: int = 1500, key: bytes | None = None, param_file: str | os.PathLike | None = None):
        self.p = profile
        self.mod = build(profile, sanitize, key)
        self.ffi, self.lib = self.mod.ffi, self.mod.lib
        self.plant = Plant(plant, z0=z0)
        self.pass_us = pass_us
        self.t_us = 0
        self._t_plant_us = 0
        self._pwm = int(round(profile.neutral_us))
        self._max_step_us = int(round(1e6 / profile.rate_hz))
        rho = profile.sensor["fluid_density_kg_m3"]
        p_surf = profile.sensor["surface_pressure_pa"]
        self.sensor = MS5837Model(profile.sensor["model"], now_us=lambda: self.t_us,
                                  water=lambda: (p_surf + rho * G * self._depth_now(), temp_centi_c))
        self.log = ([], [], [], [])
        self.on_pass = None           # called after every pass when run_until is given none (host/faults.py)
        self._install_callbacks()
        self.param_file = None if param_file is None else os.fspath(param_file)
        self._load_flash()
        self.lib.host_boot(0)

    def _load_flash(self) -> None:
        """The parameter flash from `param_file` (missing: erased), or an erased one without a file."""
        path = self.ffi.NULL if self.param_file is None else self.param_file.encode()
        if self.lib.host_param_file(path) != 0:
            from codegen.errors import AbcDepthError

            raise AbcDepthError(f"--param-file {self.param_file}: path too long (at most 1023 bytes)")

    def power_cycle(self) -> None:
        """Power off and on: the RAM is gone, the parameter flash (its file) stays; boots at the current time."""
        self._load_flash()
        self.lib.host_boot(self.t_us & 0xFFFFFFFF)

    def _depth_now(self) -> float:
        self._advance_plant()
        return self.plant.measure()

    def _advance_plant(self) -> None:
        """Bring the plant to now under the PWM held since the last change, in pieces of at most one
        control period (each integrated with the plant's substeps), however long the gap."""
        u = float(self._pwm - self.p.neutral_us)
        while self._t_plant_us < self.t_us:
            dt_us = min(self.t_us - self._t_plant_us, self._max_step_us)
            self.plant.advance(u, dt_us * 1e-6)
            self._t_plant_us += dt_us

    def _install_callbacks(self) -> None:
        ffi, sensor = self.ffi, self.sensor

        @ffi.def_extern(name="host_i2c_write")
        def _w(addr, buf, n):
            return sensor.write(addr, bytes(ffi.buffer(buf, n)))

        @ffi.def_extern(name="host_i2c_read")
        def _r(addr, buf, n):
            rc, data = sensor.read(addr, n)
            if rc == 0:
                ffi.memmove(buf, data, n)
            return rc

    def get(self, name: str) -> int:
        """host_get(HOST_<name>): the id comes from the compiled enum in hal_host.h."""
        return self.lib.host_get(getattr(self.lib, "HOST_" + name))

    def telem(self, name: str) -> int:
        """host_telem(HOST_TELEM_<name>)."""
        return self.lib.host_telem(getattr(self.lib, "HOST_TELEM_" + name))

    def run_until(self, t_end_us: int, on_pass=None) -> None:
        """Superloop passes until t_end_us; the plant follows the port's PWM."""
        lib = self.lib
        on_pass = on_pass if on_pass is not None else self.on_pass
        while self.t_us < t_end_us:
            self.t_us += self.pass_us
            lib.host_pass(self.t_us & 0xFFFFFFFF)
            pwm = lib.host_get(lib.HOST_PWM)
            if pwm != self._pwm:
                self._advance_plant()
                self._pwm = pwm
            if on_pass is not None:
                on_pass(self)
        self._advance_plant()

    def take_log(self):
        """Drain the per-control-step log: (depth_um fed, pwm_us out, time_us, setpoint_um), appended to self.log."""
        n_max = 4096
        d = self.ffi.new("int32_t[]", n_max)
        p = self.ffi.new("int32_t[]", n_max)
        t = self.ffi.new("uint32_t[]", n_max)
        s = self.ffi.new("int32_t[]", n_max)
        n = self.lib.host_log_take(d, p, t, s, n_max)
        for lst, arr in zip(self.log, (d, p, t, s)):
            lst.extend(arr[0:n])
        return n


def simulate_firmware(profile: Profile, plant: PlantParams, z0: float, schedule: Schedule, duration: float,
                      warmup: float = 0.0, pass_us: int = 1000, fw: FirmwareSim | None = None) -> Run:
    """Closed loop of the whole application; one row per control period after the warm-up.

    The warm-up (and the ESC arming time, which comes first) holds z0 as the set-point.
    """
    fw = fw or FirmwareSim(profile, plant, z0, pass_us)
    arm_us = int(round(profile.firmware["arming_s"] * 1e6))
    t0_us = arm_us + int(round(warmup * 1e6))
    fw.lib.host_set_setpoint(int(round(z0 * 1e6)))
    for t in range(0, t0_us, 60_000_000):
        fw.run_until(min(t0_us, t + 60_000_000))
        fw.take_log()
    rows = {k: [] for k in ("t", "z", "zm", "zd", "pwm", "mode", "u", "s", "se", "dm")}
    period_us = int(round(1e6 / profile.rate_hz))
    n = int(round(duration * profile.rate_hz))
    for k in range(n):
        t_rel = k * period_us
        zd = setpoint_at(schedule, t_rel * 1e-6)
        fw.lib.host_set_setpoint(int(round(zd * 1e6)))
        fw.run_until(t0_us + t_rel + period_us)
        if k % 1000 == 999:
            fw.take_log()
        rows["t"].append(t_rel * 1e-6)
        rows["z"].append(fw.plant.z)
        rows["zm"].append(fw.get("DEPTH_UM") * 1e-6)
        rows["zd"].append(zd)
        rows["pwm"].append(fw.get("PWM"))
        rows["mode"].append(fw.get("MODE"))
        rows["u"].append(fw.get("PWM") - profile.neutral_us)
        rows["s"].append(fw.get("CTL_S"))
        rows["se"].append(fw.get("CTL_S_EPS"))
        rows["dm"].append(fw.get("CTL_DM"))
    a = {k: np.array(v, dtype=float) for k, v in rows.items()}
    run = Run(a["t"], a["z"], a["zm"], a["zd"], a["zd"], a["u"], a["pwm"], a["s"], a["se"], np.zeros(n), a["dm"],
              meta={"controller": "firmware", "z0": z0, "profile": profile.name, "plant": plant.name,
                    "dt": 1.0 / profile.rate_hz})
    fw.take_log()
    run.fw = fw
    run.fw_log = fw.log
    return run
