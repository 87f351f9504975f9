"""The calibration record down the link: DEBUG_FLOAT_ARRAY "CALREC" frames decoded into rows.

Layout (its one home: codegen/calibration.py, RECORD_*): data[0] the sequence number of the
frame's first sample, data[1] the samples in the frame, data[2] the depth before the first sample
(RECORD_DEPTH_UM units), data[3] the table entry + 64 x flags (1 recovery, 2 the run's last frame),
data[4] the sample period (µs); then one 24-bit word per sample: the depth change (13 bits) and the
PWM (11 bits, µs).  Each frame decodes on its own (its base depth), so a lost frame loses only its
samples; the sequence numbers show where.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from codegen import calibration as cal

from .writers import text_of


def is_record(msg) -> bool:
    return (msg.get_type() == "DEBUG_FLOAT_ARRAY" and text_of(msg.name) == cal.RECORD_NAME
            and msg.array_id == cal.RECORD_ARRAY_ID)


@dataclass
class CalRecord:
    """The samples of one calibration run, by sequence number, as frames arrive (in any order)."""

    sysid: int = 1
    samples: dict = field(default_factory=dict)   # seq -> (depth_m, pwm_us)
    period_us: int | None = None
    entry: int = 0                 # the table entry of the latest frame
    recovering: bool = False
    ended: bool = False
    frames: int = 0
    last_seq: int = -1             # the newest sample's sequence number

    def update(self, msg) -> bool:
        """Take one frame (True if it was a record frame of this vehicle)."""
        if msg.get_srcSystem() != self.sysid or not is_record(msg):
            return False
        d = msg.data
        seq, n, base, state, period = (int(round(x)) for x in d[:len(cal.RECORD_HEADER)])
        n = max(0, min(n, cal.RECORD_MAX_PER_FRAME))
        words = d[len(cal.RECORD_HEADER):len(cal.RECORD_HEADER) + n]
        depths, pwm = cal.record_words_decode(base, [int(round(w)) for w in words])
        for k, (q, u) in enumerate(zip(depths, pwm)):
            self.samples[seq + k] = (q * cal.RECORD_DEPTH_UM * 1e-6, float(u))
        self.period_us = period
        self.frames += 1
        if seq + n - 1 >= self.last_seq:
            self.last_seq = seq + n - 1
            self.entry = state % cal.RECORD_STATE_FLAGS
            flags = state // cal.RECORD_STATE_FLAGS
            self.recovering = bool(flags & cal.RECORD_FLAG_RECOVERY)
            self.ended = self.ended or bool(flags & cal.RECORD_FLAG_ENDED)
        return True

    @property
    def n(self) -> int:
        return self.last_seq + 1

    @property
    def lost(self) -> int:
        """Samples missing between the first and the newest."""
        return max(0, self.n - len(self.samples))

    @property
    def last(self) -> tuple[float, float] | None:
        return self.samples.get(self.last_seq)

    def rows(self) -> tuple[list[float], list[float], list[float], list[int]]:
        """(time_s, depth_m, pwm_us, filled) for every sample from 0 to the newest, evenly spaced:
        a lost sample's depth is interpolated between its received neighbours and its PWM is the
        previous received one's (filled = 1)."""
        dt = (self.period_us or 0) * 1e-6
        seqs = sorted(self.samples)
        t, z, p, filled = [], [], [], []
        for i in range(self.n):
            t.append(i * dt)
            if i in self.samples:
                zi, pi = self.samples[i]
                filled.append(0)
            else:
                prev = max((s for s in seqs if s < i), default=None)
                nxt = min((s for s in seqs if s > i), default=None)
                a = self.samples[prev] if prev is not None else self.samples[nxt]
                b = self.samples[nxt] if nxt is not None else a
                w = (i - prev) / (nxt - prev) if prev is not None and nxt is not None else 0.0
                zi, pi = a[0] + w * (b[0] - a[0]), a[1]
                filled.append(1)
            z.append(zi)
            p.append(pi)
        return t, z, p, filled

    def csv_text(self) -> str:
        """The CSV `abcdepth calibrate --from-log` reads (time_s, depth_m, pwm_us; filled marks a lost sample)."""
        out = ["time_s,depth_m,pwm_us,filled"]
        for t, z, p, f in zip(*self.rows()):
            out.append(f"{t:.3f},{z:.5f},{p:.0f},{f}")
        return "\n".join(out) + "\n"


def write_record_csv(rec: CalRecord, path) -> None:
    """The record's CSV at `path`, whole or not at all (a temporary name, then renamed)."""
    import os
    from pathlib import Path

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_text(rec.csv_text())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
