"""`abcdepth vehicle`: the host build of the whole firmware against the plant, speaking MAVLink on a serial port.

The simulated vehicle runs in real time (or `speed` times faster); the firmware's UART
bytes go to the port and the port's bytes come back into the firmware's UART, so a
developer can point the logger, MAVProxy or QGroundControl at it.  With `pty=True` a pty
pair is created and the name to connect to is printed on stdout.
"""
from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time
import tty

from codegen.profile import Profile, ProfileError

from .firmware_sim import FirmwareSim
from .plant import PlantParams
from .sim import Schedule, setpoint_at

CHUNK_US = 10_000


class PtyPort:
    """The master side of a new pty pair; `name` is the slave to open (like a serial device)."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.name = os.ttyname(self.slave)
        os.set_blocking(self.master, False)

    #: a pty that takes nothing for this long has no reader: its bytes are dropped, as a radio whose
    #: buffer is full drops them, instead of stopping the vehicle (the pty holds seconds of telemetry)
    STALL_S = 1.0

    dropped = 0

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        t_stall = None
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                now = time.monotonic()
                if t_stall is None:
                    t_stall = now
                elif now - t_stall > self.STALL_S:
                    self.dropped += len(view)
                    return
                select.select([], [self.master], [], 0.05)
                continue
            t_stall = None
            view = view[n:]

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def fw_baud(profile) -> int:
    """The UART rate the firmware is built for (the profile's [telemetry] baud, APP_UART_BAUD)."""
    from codegen.contract import settings_values

    return dict((s.name, v) for s, v in settings_values(profile))["APP_UART_BAUD"]


def param_flash_bytes(board: str = "host") -> int:
    """Bytes of the parameter flash's file: two sectors, HOST_PARAM_SECTOR_BYTES of the host port
    (firmware_stm32/host/hal_host.h) or the board's 128 KB flash sectors (the virtual board)."""
    import re

    from codegen.resources import firmware_dir

    if board == "elf":
        from host.vboard.clock import ParamFlash

        return 2 * ParamFlash.SECTOR
    m = re.search(r"#define\s+HOST_PARAM_SECTOR_BYTES\s+(\d+)u", (firmware_dir() / "host" / "hal_host.h").read_text())
    if m is None:
        raise RuntimeError("hal_host.h: HOST_PARAM_SECTOR_BYTES not found")
    return 2 * int(m.group(1))


class SerialPort:
    """A pyserial URL (device, socket://, loop://)."""

    def __init__(self, url: str, baud: int):
        import serial

        try:
            self.s = serial.serial_for_url(url, baudrate=baud, timeout=0)
        except (serial.SerialException, ValueError) as exc:
            raise ProfileError(f"--port {url}: cannot open ({exc}); give a serial device, socket://host:port or use --pty") from None
        self.name = url

    def write(self, data: bytes) -> None:
        self.s.write(data)

    def read(self) -> bytes:
        return self.s.read(4096)

    def close(self) -> None:
        self.s.close()


def run_vehicle(profile: Profile, plant: PlantParams, port, z0: float, schedule: Schedule, duration: float | None,
                speed: float = 1.0, out_csv: str | None = None, status=sys.stderr, key: bytes | None = None,
                param_file: str | None = None, faults=None) -> dict:
    """Run until `duration` s of vehicle time (or forever); return counters.

    `key` builds MAVLink signing into the host build (the same generated header as `make firmware
    SIGNING_KEY=...`): the vehicle signs its frames and takes only signed commands. `param_file`: the
    parameter flash (the host port keeps it in that file). `faults`: sensor faults (host/faults.py
    FaultSpec list) with their times from the vehicle's boot."""
    fw = FirmwareSim(profile, plant, z0, key=key, param_file=param_file)
    if faults:
        from .faults import Injector

        Injector(list(faults), t0_us=0).attach(fw)
    buf = fw.ffi.new("uint8_t[]", 4096)
    csv = open(out_csv, "w", buffering=1) if out_csv else None
    if csv:
        csv.write("time_s,depth_true_m,depth_meas_m,setpoint_m,pwm_us,mode,cal\n")
    last_sched = None
    sent = received = 0
    interrupted = False
    t_wall0 = time.monotonic()
    logged = 0
    stop = []
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C / SIGTERM set a flag the loop reads: raised as KeyboardInterrupt it could land inside a
        # cffi callback of the host port (the sensor's bus), where it would be reported and lost
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda *_: stop.append(1))
    try:
        while (duration is None or fw.t_us < duration * 1e6) and not stop:
            t = fw.t_us * 1e-6
            sp = setpoint_at(schedule, t)
            if sp != last_sched:  # a scheduled change; uplink set-points hold until the next one
                fw.lib.host_set_setpoint(int(round(sp * 1e6)))
                last_sched = sp
            fw.run_until(fw.t_us + CHUNK_US)
            n = fw.lib.host_uart_take(buf, 4096)
            if n:
                port.write(bytes(fw.ffi.buffer(buf, n)))
                sent += n
            data = port.read()
            if data:
                fw.lib.host_uart_give(data, len(data))
                received += len(data)
            if csv:
                fw.take_log()
                depth, pwm, tus, spl = fw.log
                for i in range(logged, len(depth)):
                    csv.write(f"{tus[i] * 1e-6:.6f},{fw.plant.z:.6f},{depth[i] * 1e-6:.6f},{spl[i] * 1e-6:.6f},{pwm[i]},"
                              f"{fw.get('MODE')},{fw.get('CAL_ACTIVE')}\n")
                logged = len(depth)
            lag = fw.t_us * 1e-6 / speed - (time.monotonic() - t_wall0)
            if lag > 0:
                time.sleep(lag)
    except KeyboardInterrupt:   # stopped (Ctrl-C): the counters so far
        interrupted = True
    finally:
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        if csv:
            csv.close()
    interrupted = interrupted or bool(stop)
    return {"bytes_sent": sent, "bytes_received": received, "frames_sent": fw.telem("FRAMES_SENT"),
            "uplink_frames": fw.telem("RX_FRAMES"), "refused": fw.telem("REFUSED"), "acks": fw.telem("ACKS"),
            "uplink_refused": uplink_refusals(fw), "duplicates": fw.lib.telem_count(fw.lib.TELEM_COUNT_RX_DUPLICATES),
            "interrupted": interrupted}


#: the firmware's uplink refusal counters (telemetry.h telem_count), by the name a summary shows
REFUSAL_COUNTERS = {"not from a ground station": "RX_NOT_GCS", "MAVLink 1": "RX_MAVLINK1", "unsigned": "RX_UNSIGNED",
                    "bad signature": "RX_BAD_SIGNATURE", "replayed": "RX_REPLAYED", "stale": "RX_STALE",
                    "signed but no key built in": "RX_SIGNED_NO_KEY", "timestamp too far ahead": "RX_FUTURE",
                    "oversize payload": "RX_OVERSIZE", "signed before the stored timestamp floor": "RX_BEFORE_FLOOR"}


def uplink_refusals(fw) -> dict:
    return {name: fw.lib.telem_count(getattr(fw.lib, "TELEM_COUNT_" + c)) for name, c in REFUSAL_COUNTERS.items()}
