"""Power cuts over the parameter log on the host port (issue 25, item 5): the whole firmware (host build), its
flash cut at seeded random instants - inside a record's words, inside a sector erase, inside a signing-floor
record, between operations, and during the boot - then powered on again from what the cut left.

Each cut is a torn operation of the host port's flash model (hal_host.h `host_param_cut`: a word with a random
part of its bits programmed, an erase that stopped part way with random bits set where it stopped); after it
nothing reaches the flash until the power cycle. After every power-on the checks are:

- the PWM is the profile's neutral from the first pass until depth control starts, and depth control starts
  within the arming time plus 1 s (no boot loop);
- the parameters loaded are, bit for bit, either those of the last record completed before the cut
  ("committed") or those of the record the cut tore ("in flight"), never a mix, and the boot found them in
  flash (not the profile's fall-back);
- a signed build's stored signing floor is one of the same two, never lower than the committed one;
- every parameter in force is inside its box (params_check).

The log's sectors are made small (`sector_bytes`, default 8 records) so that the log rolls over, and erases
happen, every few records. `run()` is what tests/firmware/test_power_cut.py (short) and
bench/power_cut_bench.py (long) call; it returns the counts.
"""
from __future__ import annotations

import random
import struct
from dataclasses import dataclass, field
from pathlib import Path

from codegen.contract import PARAMS

KINDS = ("word", "erase", "floor", "between", "boot")
MAX_STEPS = 8          # schedule steps per power-on (an erase cut: up to 3 x, until the log rolls over)
PASS_US = 2000         # the superloop's pass on the host port (the firmware is time-driven: any pass works)


@dataclass
class Report:
    seed: int
    signed: bool
    cuts: dict = field(default_factory=lambda: {k: 0 for k in KINDS})
    loaded_committed: int = 0
    loaded_in_flight: int = 0
    records: int = 0
    erases: int = 0
    violations: list = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.cuts.values())

    def as_dict(self) -> dict:
        return {"seed": self.seed, "signed": self.signed, "cuts": dict(self.cuts), "total": self.total,
                "loaded_committed": self.loaded_committed, "loaded_in_flight": self.loaded_in_flight,
                "records_written": self.records, "erases": self.erases, "violations": len(self.violations),
                "first_violations": self.violations[:5]}


class _Signer:
    """A ground station signing with pymavlink (mavutil's setup_signing), its clock set by the caller."""

    def __init__(self, key: bytes):
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common as m2

        self.m2 = m2
        self.mav = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        mavutil.mavfile.setup_signing(self, key, sign_outgoing=True)

    def heartbeat(self, ts: int) -> bytes:
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, ts)
        m = self.m2.MAVLink_heartbeat_message(self.m2.MAV_TYPE_GCS, self.m2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        return m.pack(self.mav)


class _Vehicle:
    def __init__(self, profile, plant, pfile: Path, key: bytes | None, sector_bytes: int):
        from host.firmware_sim import FirmwareSim

        self.fw = FirmwareSim(profile, plant, z0=0.5, key=key, param_file=pfile, pass_us=PASS_US)
        self.lib = self.fw.lib
        if self.lib.host_param_sector_bytes(sector_bytes) != 0:
            raise ValueError(f"sector_bytes {sector_bytes}: 64 .. 16384, a multiple of 4")
        self.signed = key is not None
        self.n = self.lib.host_param_count()
        self.neutral = int(round(profile.neutral_us))
        self.buf = self.fw.ffi.new("uint8_t[]", 4096)

    def stat(self, what) -> int:
        return self.lib.host_param_stat(what if isinstance(what, int) else getattr(self.lib, "PARAMS_STAT_" + what))

    def snapshot(self) -> tuple:
        """The values in force as float32 bits, and (signed) the stored floor: what a record written now holds."""
        vals = tuple(struct.unpack("<I", struct.pack("<f", self.lib.host_param_get(i)))[0] for i in range(self.n))
        floor = (self.stat(103) | self.stat(104) << 32) if self.signed else 0
        return vals, floor

    def drain(self) -> None:
        while self.lib.host_uart_take(self.buf, 4096):
            pass


def run(cuts: int = 1000, seed: int = 1, signed: bool = False, workdir: str | Path = ".", profile=None, plant=None,
        sector_records: int = 8, progress=None) -> Report:
    """`cuts` power cuts with the seeded schedule; the counts and any violation (Report)."""
    from codegen.profile import load_profile
    from host.plant import load_plant

    profile = profile if profile is not None else load_profile()
    plant = plant if plant is not None else load_plant()
    rng = random.Random(seed)
    key = bytes(random.Random(seed ^ 0x5EC).randrange(256) for _ in range(32)) if signed else None
    pfile = Path(workdir) / f"powercut-{'signed' if signed else 'unsigned'}-{seed}.bin"
    pfile.unlink(missing_ok=True)
    n_words = 3 + len(PARAMS) + len(getattr(profile, "tunable", ()) or ()) + (2 if signed else 0) + 1
    v = _Vehicle(profile, plant, pfile, key, 4 * n_words * sector_records)
    lib, fw, rep = v.lib, v.fw, Report(seed, signed)
    signer = _Signer(key) if signed else None
    names = [q.name for q in PARAMS]
    # parameters the schedule changes: the gate's (at once) and the tunable gains; not the ids, rates, arming time
    movable = [names.index(n) for n in ("GATE_NOISE_M", "GATE_SPEED_MAX", "GATE_ACCEL_MAX", "GATE_REJECT_MAX")]
    movable += list(range(len(PARAMS), v.n))
    boxes = {i: PARAMS[i].range_in(profile) for i in movable if i < len(PARAMS)}
    for t_i, t in enumerate(getattr(profile, "tunable", ()) or ()):
        boxes[len(PARAMS) + t_i] = (t.lo, t.hi)
    arming_i = names.index("ARMING_S")
    ts = [1_000_000 * 100_000]   # the ground station's signing clock (10 us units): 2015 + about 11.6 days

    def value_for(i):
        lo, hi = boxes[i]
        x = rng.uniform(lo, hi)
        return float(round(x)) if i < len(PARAMS) and PARAMS[i].whole else x

    def violation(text):
        rep.violations.append(f"cut {rep.total}: {text}")

    try:
        # the first boot: a short arming time, committed before the cuts begin
        fw.power_cycle()
        fw.run_until(fw.t_us + 3_500_000)
        lib.host_param_set(arming_i, 0.5)
        fw.run_until(fw.t_us + 50_000)
        committed, in_flight = v.snapshot(), None
        arming_us = 500_000
        for c in range(cuts):
            # ---- power on, from what the last cut left ----
            fw.power_cycle()
            v.drain()
            loaded = v.snapshot()
            if lib.host_param_stat(lib.PARAMS_STAT_ORIGIN) != lib.PARAMS_FROM_FLASH:
                violation(f"boot origin {lib.host_param_stat(lib.PARAMS_STAT_ORIGIN)}, not the flash")
            if loaded == committed:
                rep.loaded_committed += 1
            elif in_flight is not None and loaded == in_flight:
                rep.loaded_in_flight += 1
            else:
                diff = [names[i] if i < len(names) else f"gain{i - len(names)}" for i in range(v.n)
                        if loaded[0][i] != committed[0][i]]
                violation(f"loaded neither the committed nor the in-flight record (differs in {diff}, "
                          f"floor {loaded[1]} vs {committed[1]})")
            if signed and loaded[1] < committed[1]:
                violation(f"signing floor went back: {loaded[1]} < {committed[1]}")
            if not all(lib.host_param_ok(i) for i in range(v.n)):
                violation("a parameter outside its box")
            committed, in_flight = loaded, None
            kind = rng.choice(KINDS if signed else tuple(k for k in KINDS if k != "floor"))
            # ---- the boot: neutral until depth control, which starts within the arming time + 1 s ----
            t_boot, boot_cut = fw.t_us, (rng.randrange(1, arming_us + 200_000) if kind == "boot" else None)
            while lib.host_get(lib.HOST_MODE) != 1:
                if lib.host_get(lib.HOST_PWM) != v.neutral:
                    violation(f"PWM {lib.host_get(lib.HOST_PWM)} during the boot")
                    break
                if boot_cut is not None and fw.t_us - t_boot >= boot_cut:
                    break
                if fw.t_us - t_boot > arming_us + 1_000_000:
                    violation("depth control never started (boot loop)")
                    break
                fw.run_until(fw.t_us + PASS_US)
            if kind == "boot":
                rep.cuts["boot"] += 1
                continue
            # ---- the schedule: changes, disarm/arm (the idle edge writes), signed frames (floor records) ----
            if kind == "word":
                lib.host_param_cut(0, rng.randrange(3 * n_words), rng.getrandbits(32) | 1)
            elif kind == "erase":
                lib.host_param_cut(1, 0, rng.getrandbits(32) | 1)
            elif kind == "floor":
                lib.host_param_cut(0, rng.randrange(n_words), rng.getrandbits(32) | 1)
            writes0, errors0 = v.stat("WRITES"), v.stat("ERRORS")
            erases0 = lib.host_param_stat(100)
            cut_at = rng.randrange(1, MAX_STEPS) if kind == "between" else None
            steps = 0
            while steps < (3 * MAX_STEPS if kind == "erase" else MAX_STEPS) and not lib.host_param_stat(102):
                steps += 1
                if kind == "floor":
                    ts[0] += 25 * 100_000          # inside the 30 s window ahead: every third frame a floor record
                    raw = signer.heartbeat(ts[0])
                    lib.host_uart_give(raw, len(raw))
                    fw.run_until(fw.t_us + 20_000)
                else:
                    i = rng.choice(movable)
                    lib.host_param_set(i, value_for(i))
                    if rng.random() < 0.5:
                        lib.host_set_armed(0)      # the idle edge: the held values written 1 s after the last record
                        fw.run_until(fw.t_us + 1_050_000)
                        lib.host_set_armed(1)
                    fw.run_until(fw.t_us + 20_000)
                w, e = v.stat("WRITES"), v.stat("ERRORS")
                if w != writes0:
                    snap = v.snapshot()
                    if e == errors0 and not lib.host_param_stat(102):
                        committed = snap           # a record completed and read back
                    else:
                        in_flight = snap           # the record the cut tore (or that went into a dead flash)
                    writes0, errors0 = w, e
                v.drain()
                if kind == "between" and steps >= cut_at:
                    break
            fired = lib.host_param_stat(102) == 1
            rep.cuts[kind if fired or kind == "between" else "between"] += 1
            rep.records += v.stat("WRITES")
            rep.erases += lib.host_param_stat(100) - erases0
            if progress is not None and (c + 1) % 100 == 0:
                progress(c + 1, rep)
        return rep
    finally:
        lib.host_param_sector_bytes(16384)
        lib.host_param_cut(-1, 0, 0)
