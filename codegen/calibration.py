"""The thruster/vehicle calibration procedure as data (issue 16): its one home.

The procedure is a table of segments that the firmware plays and that the simulated vehicle
(host/calibrate/) plays the same way.  Each segment holds either a fixed PWM increment u (µs
about neutral, open loop) or a depth hold (HOLD: the vehicle's own controller holds the
envelope's centre depth).  The schedule is an *interleaved staircase*:

    start hold | f(o1) r(o1') hold | f(o2) r(o2') hold | ... | f(on) r(on') hold

f(1) < f(2) < ... < f(n) = floor(u_cr) are the stairs of the forward staircase (from inside the
dead-zone out to the forward saturation, at most `step_us` apart), r(1) > ... > r(n) = ceil(u_cl)
the reverse one's; every stair lasts `settle_s`, every hold `hold_s`.  The stairs are played in
a low-discrepancy order o (van der Corput's, `play_order`; the reverse side's shifted by n/2),
not in a row: so each side's stairs beyond its dead-zone edge, wherever that edge is, are
spread over the whole run, and a slow drift of the thrust slopes or a slow disturbance
separates from the thrust in the fit instead of biasing it; each pair pushes the vehicle one
way then the other, and the hold after each pair brings it back to the centre of the depth
envelope.  No command leaves [ceil(u_cl), floor(u_cr)].

The envelope rules (played by the firmware and by host/calibrate/procedure.py):
- a *recovery* (controller depth hold at the centre) starts when the depth leaves
  [min_depth + margin, max_depth - margin]; it ends when the depth is back within
  `recovery_band(profile)` of the centre, and the interrupted segment is then played again
  from its start (the procedure's clock stands still during a recovery);
- abort (PWM to neutral, the procedure ends) when: the depth leaves [min_depth, max_depth];
  a depth sample is missing or implausible (the firmware's sensor fault); no ground-station
  heartbeat for `link_timeout_s`; an abort command; a recovery longer than
  `recovery_timeout_s`;
- the procedure ends after the last segment or after `max_duration_s` in all, recoveries
  included, whichever comes first.

Pure Python (no numpy): the firmware's generator can render `table(profile)` into C.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: the table's marker for a depth-hold segment (u_us field); no PWM increment is this small
HOLD_US = -32768
#: the firmware's table has room for this many entries
MAX_ENTRIES = 64
#: a recovery ends when the depth is back within this share of the envelope's half-width
RECOVERY_BAND_SHARE = 0.25

PURPOSES = ("hold", "staircase-forward", "staircase-reverse")


@dataclass(frozen=True)
class Segment:
    """One step of the procedure: from `start_s` for `duration_s`, PWM increment `u_us` or a hold (u_us None)."""

    start_s: float
    duration_s: float
    u_us: int | None      # None: depth hold at the envelope's centre
    purpose: str          # one of PURPOSES

    @property
    def hold(self) -> bool:
        return self.u_us is None


def band(profile) -> tuple[int, int]:
    """The PWM increments the procedure may command: [ceil(u_cl), floor(u_cr)], µs."""
    return math.ceil(profile.u_cl), math.floor(profile.u_cr)


#: stair levels are end * (k / n) ** LEVEL_POWER: below 1, denser towards the saturation, where the
#: thrust beyond an edge close to it must still be sampled
LEVEL_POWER = 0.7


def _levels(end: int, n: int) -> list[int]:
    """n integer levels from just off 0 out to `end` (inclusive): end * (k / n) ** LEVEL_POWER, k = 1..n."""
    return [int(round(end * (k / n) ** LEVEL_POWER)) for k in range(1, n + 1)]


def _vdc(k: int) -> float:
    """Van der Corput's radical inverse of k in base 2 (0.1, 0.01, 0.11, ... in binary)."""
    x, f = 0.0, 0.5
    while k:
        x, k, f = x + f * (k & 1), k >> 1, f / 2
    return x


def play_order(n: int) -> list[int]:
    """The order in which the n stair levels are played: a low-discrepancy permutation of 0..n-1."""
    return sorted(range(n), key=_vdc)


def schedule(profile) -> list[Segment]:
    """The procedure's segments for `profile` (its [thruster] saturation_us and [calibration] keys)."""
    c = profile.calibration
    lo, hi = band(profile)
    n = max(2, math.ceil(max(hi, -lo) / c["step_us"]))
    n = min(n, (MAX_ENTRIES - 1) // 3)
    fwd, rev = _levels(hi, n), _levels(lo, n)
    segs: list[Segment] = []
    t = 0.0

    def add(dur: float, u: int | None, purpose: str) -> None:
        nonlocal t
        segs.append(Segment(round(t, 3), float(dur), u, purpose))
        t += dur

    order = play_order(n)
    add(c["start_hold_s"], None, "hold")
    for j in range(n):
        f, r = fwd[order[j]], rev[order[(j + n // 2) % n]]
        add(c["settle_s"], f, "staircase-forward")
        add(c["settle_s"], r, "staircase-reverse")
        add(c["hold_s"], None, "hold")
    return segs


def duration_s(profile) -> float:
    """The table's playing time (without recoveries), s."""
    s = schedule(profile)[-1]
    return s.start_s + s.duration_s


def table(profile) -> list[tuple[int, int]]:
    """The schedule as the firmware's table: [(duration_ms, u_us or HOLD_US), ...], at most MAX_ENTRIES."""
    out = [(int(round(s.duration_s * 1000)), HOLD_US if s.hold else int(s.u_us)) for s in schedule(profile)]
    assert len(out) <= MAX_ENTRIES
    return out


def envelope(profile) -> dict[str, float]:
    """The depth envelope (m): its edges, the recovery trigger lines, the centre and the recovery band."""
    c = profile.calibration
    lo, hi = c["min_depth_m"], c["max_depth_m"]
    centre = 0.5 * (lo + hi)
    return {"min_depth_m": lo, "max_depth_m": hi, "trigger_low_m": lo + c["margin_m"],
            "trigger_high_m": hi - c["margin_m"], "centre_m": centre,
            "recovery_band_m": RECOVERY_BAND_SHARE * (0.5 * (hi - lo) - c["margin_m"])}


def firmware_constants(profile) -> dict[str, int]:
    """The procedure's numbers in the firmware's units (µm, ms), for the generator's template."""
    e, c = envelope(profile), profile.calibration
    um = lambda m: int(round(m * 1e6))  # noqa: E731
    ms = lambda s: int(round(s * 1e3))  # noqa: E731
    return {"CAL_MIN_DEPTH_UM": um(e["min_depth_m"]), "CAL_MAX_DEPTH_UM": um(e["max_depth_m"]),
            "CAL_TRIGGER_LOW_UM": um(e["trigger_low_m"]), "CAL_TRIGGER_HIGH_UM": um(e["trigger_high_m"]),
            "CAL_CENTRE_UM": um(e["centre_m"]), "CAL_RECOVERY_BAND_UM": um(e["recovery_band_m"]),
            "CAL_LINK_TIMEOUT_MS": ms(c["link_timeout_s"]), "CAL_RECOVERY_TIMEOUT_MS": ms(c["recovery_timeout_s"]),
            "CAL_MAX_DURATION_MS": ms(c["max_duration_s"]), "CAL_HOLD_US": HOLD_US,
            "CAL_N_ENTRIES": len(table(profile))}


# ---------------------------------------------------------------------------------------------
# The record the firmware sends down the link during a calibration (DEBUG_FLOAT_ARRAY "CALREC")
# ---------------------------------------------------------------------------------------------
#: the MAVLink command that starts (param1 = 1) or aborts (param1 = 0) the procedure
COMMAND = 31010            # MAV_CMD_USER_1
#: DEBUG_FLOAT_ARRAY name (char[10]) and array id (ABCSTATE is 1, PIDSTATE 2: codegen/contract.py)
RECORD_NAME, RECORD_ARRAY_ID = "CALREC", 3
#: data[0..4]: sequence number of the frame's first sample (samples since the start), samples in
#: the frame, the depth before the first sample (RECORD_DEPTH_UM units), the state (the table entry
#: playing + RECORD_STATE_FLAGS x RECORD_FLAG_*), the sample period (µs)
RECORD_HEADER = ("seq", "n", "base_depth", "state", "period_us")
RECORD_STATE_FLAGS = 64
RECORD_FLAG_RECOVERY = 1  # a recovery is running
RECORD_FLAG_ENDED = 2     # the last frame of a run
#: at most this many samples per frame (data is float[58])
RECORD_MAX_PER_FRAME = 58 - len(RECORD_HEADER)
#: one sample is one 24-bit word (an integer float32 carries exactly): the depth change since the
#: previous sample in RECORD_DEPTH_UM units (RECORD_DEPTH_BITS, offset by half its range), then the
#: PWM in µs (RECORD_PWM_BITS, absolute); the depth is encoded against what the decoder has, so a
#: change too large for the field is carried into the next samples, never lost
RECORD_DEPTH_UM = 10
RECORD_DEPTH_BITS, RECORD_PWM_BITS = 13, 11
#: the longest control-period multiple a record sample may span before the budget refuses the profile
RECORD_MAX_DECIM = 8


def record_words_decode(base: int, words) -> tuple[list[int], list[int]]:
    """(depths in RECORD_DEPTH_UM units, PWM in µs) of a frame's sample words."""
    dh = 1 << (RECORD_DEPTH_BITS - 1)
    q, depths, us = int(base), [], []
    for w in words:
        w = int(w)
        q += (w >> RECORD_PWM_BITS) - dh
        depths.append(q)
        us.append(w & ((1 << RECORD_PWM_BITS) - 1))
    return depths, us


def record_words_encode(base: int, depths_um, pwm_us) -> tuple[list[int], int]:
    """The firmware's encoding (calib.c), for tests: words and the decoder's depth after the last one."""
    dh = 1 << (RECORD_DEPTH_BITS - 1)
    q, out = int(base), []
    for z, u in zip(depths_um, pwm_us):
        target = _div_round(int(z), RECORD_DEPTH_UM)
        d = max(-dh, min(dh - 1, target - q))
        q += d
        out.append(((d + dh) << RECORD_PWM_BITS) | max(0, min((1 << RECORD_PWM_BITS) - 1, int(u))))
    return out, q


def _div_round(a: int, b: int) -> int:
    """a / b rounded half away from zero (what calib.c does)."""
    return (a + b // 2) // b if a >= 0 else -((-a + b // 2) // b)
