"""`abcdepth board --elf IMAGE --pty`: the unchanged image on the virtual board, its USART1 on a real pty.

The pty's slave name is printed on stdout (one line) before the board starts; a serial client
(pyserial, `abcdepth pil --port`, `abcdepth hil --port`, `abcdepth log --port`, MAVProxy) opens it
like /dev/ttyUSB0. The bytes the image's USART1 shifts out go to the pty at the end of their frame
time, and the bytes the client writes arrive on USART1's RX one frame time apart, at the baud the
image's BRR sets (host/vboard/usart.py). No plant is attached: the MS5837 on I2C1 reads a fixed
water column (the profile's surface pressure + 5 kPa), or with `sensor=False` no device answers at
its address (every transfer is NACKed), as on a board with the sensor unplugged.

Pacing: `speed` > 0 runs board time at most `speed` times wall time (1: real time; the board is
slower where it cannot keep up); `speed` 0 runs it as fast as it goes and, while nothing is in
flight on the UART, waits for the client on the pty (board time then stands still), for protocols
that do not care how long the PC takes (PIL).
"""
from __future__ import annotations

import select
import signal
import sys
import threading
import time

CHUNK_US = 2_000.0


def run_board_pty(board, port, duration_s: float | None = None, speed: float = 1.0, status=sys.stderr,
                  chunk_us: float = CHUNK_US, stop=None) -> dict:
    """Bridge `board`'s USART1 to `port` (host.vehicle.PtyPort) until `duration_s` of board time, a signal
    (SIGINT/SIGTERM), or stop() -> True. Returns counters."""
    usart = board.usart
    flag: list = []
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: flag.append(1))
    sent = received = 0
    t = float(board.t_us)
    t_wall0, t_board0 = time.monotonic(), t
    try:
        while not flag and (duration_s is None or t < duration_s * 1e6) and not (stop and stop()):
            t += chunk_us
            board.run_us(t)
            if len(usart.tx_bytes) > sent:
                port.write(bytes(usart.tx_bytes[sent:]))
                sent = len(usart.tx_bytes)
            data = port.read()
            if data:
                usart.give(data)
                received += len(data)
            if speed > 0:
                lag = (t - t_board0) * 1e-6 / speed - (time.monotonic() - t_wall0)
                if lag > 0:
                    time.sleep(lag)
            elif not data and not usart.rx_queue and usart.shifting is None:
                select.select([port.master], [], [], 0.05)   # idle: wait for the client
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    return {"bytes_sent": sent, "bytes_received": received, "board_s": board.t_us * 1e-6,
            "wall_s": time.monotonic() - t_wall0, "rx_overruns": usart.rx_overruns, "resets": board.m.resets,
            "interrupted": bool(flag)}


def cmd_board_pty(a, prof, elf) -> int:
    from host.vehicle import PtyPort

    from .board import VirtualBoard
    from .core import Stop

    b = VirtualBoard(elf, water=lambda: (prof.sensor["surface_pressure_pa"] + 5000.0, 1500),
                     sensor_model=prof.sensor["model"], cpi=a.cpi)
    if a.no_sensor:
        b.bus_faults.silent = True          # no device at 0x76: address NACK
    port = PtyPort()
    print(port.name, flush=True)
    print(f"board: {elf.name} on the virtual STM32F429, USART1 on {port.name}"
          f"{', no sensor on I2C1' if a.no_sensor else ''}, "
          f"{'as fast as it goes' if a.speed == 0 else f'speed x{a.speed:g}'}"
          f"{'' if a.duration else ', until stopped (Ctrl-C)'}", file=sys.stderr, flush=True)
    try:
        res = run_board_pty(b, port, a.duration, a.speed)
    except Stop as exc:
        print(f"board: the image stopped: {exc}", file=sys.stderr)
        return 1
    finally:
        port.close()
    print(f"board: {res['board_s']:.3f} s of board time in {res['wall_s']:.1f} s wall; {res['bytes_sent']} B sent, "
          f"{res['bytes_received']} B received, {res['rx_overruns']} RX overruns, {res['resets']} resets",
          file=sys.stderr)
    return 0
