"""Depth schedules known ahead and the preview reference generator (float64 reference; docs/preview.md).

A *schedule* is a list of changes (t, depth, ramp): from run time t the set-point goes to `depth`,
as a step (ramp = 0) or a straight ramp over `ramp` seconds.  It comes from a TOML file
(`--schedule FILE`), from `--setpoint` pairs, or from a profile's `[preview]` section.

The *generator* plans, from the schedule and the thrust envelope (the profile's PWM band and
dead-zone; mass with added mass, damping, net buoyancy, thrust slopes and lag of the nominal
plant), a reference r(t) with r', r'' that

- moves from one depth to the next along the minimum-time profile the envelope allows when only
  `margin` of the PWM band beyond each dead-zone edge is spent (accelerate with the thrust left
  after drag and buoyancy, decelerate with the opposite thrust plus drag), its acceleration
  smoothed over `jerk_time_s` (a jerk limit: the thruster's lag cannot follow a jump), and
- starts each move early, by the lead that minimises the squared error of r against the raw
  schedule (`lead = "optimal"`), or at the change itself (`lead = "none"`: no early start).

Every law flies the plan through its own front end: the law's set-point input is fed the value
that makes its set-point shaping filter (codegen/laws/front.py, "RF") produce exactly the planned
r, r', r'' (the filter inverted, `Feed`); with `shaping = "step"` the law gets r alone.  The law's
feed-forward ([extensions] feedforward, the nominal inverse (m + m_a) r'' + d_l r') is switched on
with the envelope's model (`preview_profile`).  Without a schedule nothing here runs.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.errors import AbcDepthError

#: the most changes a schedule may hold: what the firmware's schedule table is sized for
MAX_ITEMS = 32
DEFAULTS = {"margin": 0.7, "lead": "optimal", "after_weight": 2.0, "jerk_time_s": None, "feedforward": True}
ENVELOPE_KEYS = {"mass_kg": "pos", "net_buoyancy_n": "num", "linear_damping_n_s_per_m": "nonneg",
                 "quadratic_damping_n_s2_per_m2": "nonneg", "gain_n_per_us": "pair_pos", "time_constant_s": "pos"}
PREVIEW_KEYS = {"margin", "lead", "after_weight", "jerk_time_s", "feedforward", "schedule"} | set(ENVELOPE_KEYS)


class ScheduleError(AbcDepthError):
    """A schedule the vehicle cannot fly (or cannot read): one line, naming the item and the fix."""


@dataclass(frozen=True)
class Change:
    t: float          # run time of the change, s
    depth: float      # new set-point, m
    ramp: float = 0.0  # 0: a step; > 0: a straight ramp from the previous depth over this many s


# --------------------------------------------------------------------------- reading a schedule


def _item(where: str, t, depth, ramp=0.0) -> Change:
    for name, v in (("time", t), ("depth", depth), ("ramp", ramp)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScheduleError(f"{where}: {name} {v!r} is not a finite number; give seconds / metres")
    if t < 0:
        raise ScheduleError(f"{where}: time {t:g} s is negative; times are run time, >= 0 s")
    if ramp < 0:
        raise ScheduleError(f"{where}: ramp {ramp:g} s is negative; give 0 (a step) or a duration")
    return Change(float(t), float(depth), float(ramp))


def from_pairs(pairs, src: str = "--setpoint") -> list[Change]:
    """[(t, depth)] or [(t, depth, ramp)] -> changes (order kept: checked by `check`)."""
    out = []
    for i, p in enumerate(pairs):
        if not isinstance(p, (list, tuple)) or len(p) not in (2, 3):
            raise ScheduleError(f"{src}: item {i + 1} {p!r}: give [time_s, depth_m] or [time_s, depth_m, ramp_s]")
        out.append(_item(f"{src}: item {i + 1}", *p))
    if not out:
        raise ScheduleError(f"{src}: the schedule is empty; give at least one change")
    return out


def load_schedule(path: str | Path) -> list[Change]:
    """A schedule file: `[[change]]` tables with t_s, depth_m and optional ramp_s (docs/preview.md)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ScheduleError(f"--schedule {path}: cannot read ({exc.strerror}); give a TOML schedule file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScheduleError(f"--schedule {path.name}: not valid TOML ({exc}); fix the syntax") from None
    unknown = set(data) - {"change"}
    if unknown:
        raise ScheduleError(f"--schedule {path.name}: unknown key {sorted(unknown)[0]!r}; a schedule holds "
                            "[[change]] tables only")
    items = data.get("change")
    if not isinstance(items, list) or not items:
        raise ScheduleError(f"--schedule {path.name}: no [[change]] tables; give one per change "
                            "(t_s, depth_m, optional ramp_s)")
    out = []
    for i, it in enumerate(items):
        where = f"--schedule {path.name}: [[change]] {i + 1}"
        if not isinstance(it, dict):
            raise ScheduleError(f"{where}: not a table; give t_s, depth_m, optional ramp_s")
        bad = set(it) - {"t_s", "depth_m", "ramp_s"}
        if bad:
            raise ScheduleError(f"{where}: unknown key {sorted(bad)[0]!r}; known keys: t_s, depth_m, ramp_s")
        for k in ("t_s", "depth_m"):
            if k not in it:
                raise ScheduleError(f"{where}: {k} missing; give it")
        out.append(_item(where, it["t_s"], it["depth_m"], it.get("ramp_s", 0.0)))
    return out


# --------------------------------------------------------------------------- the envelope


@dataclass(frozen=True)
class Envelope:
    """What the generator plans with: the nominal plant (SI) and the profile's PWM band (µs)."""

    mass: float           # m + m_a, kg
    buoyancy: float       # net, upward positive, N
    d_lin: float
    d_quad: float
    tau: float            # thruster lag, s
    g_l: float            # reverse slope, N/µs
    g_r: float            # forward slope
    u_l: float
    u_r: float
    u_cl: float
    u_cr: float
    margin: float         # share of the net force (band beyond the dead-zone edge, after buoyancy) the plan uses
    jerk_time: float      # the plan's acceleration is averaged over this many s

    def force(self, direction: int) -> float:
        """The net force (N) the plan may use to accelerate downward (+1) or upward (-1) from rest:
        `margin` of what the band beyond the dead-zone edge gives after the net buoyancy."""
        return self.margin * self.full_force(direction)

    def full_force(self, direction: int) -> float:
        """The net force (N) the whole band beyond the dead-zone edge gives, after buoyancy."""
        if direction > 0:
            return self.g_r * (self.u_cr - self.u_r) - self.buoyancy
        return self.g_l * (self.u_l - self.u_cl) + self.buoyancy

    def drag(self, w: float) -> float:
        return self.d_lin * w + self.d_quad * w * w

    def cruise(self, direction: int) -> float:
        """The speed (m/s, > 0) at which drag eats the whole planned force."""
        f = self.force(direction)
        if self.d_quad > 0:
            return (-self.d_lin + math.sqrt(self.d_lin ** 2 + 4.0 * self.d_quad * f)) / (2.0 * self.d_quad)
        return f / self.d_lin if self.d_lin > 0 else math.inf


def _opt(sec: dict, key: str, src: str, kind: str):
    v = sec[key]
    where = f"{src}: [preview] {key}"
    if kind == "pair_pos":
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                            and x > 0 for x in v)):
            raise ScheduleError(f"{where} must be [reverse, forward] N/µs, both > 0")
        return [float(x) for x in v]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScheduleError(f"{where} must be a finite number")
    if (kind == "pos" and v <= 0) or (kind == "nonneg" and v < 0):
        raise ScheduleError(f"{where} must be {'> 0' if kind == 'pos' else '>= 0'}")
    return float(v)


def settings(profile) -> dict:
    """The profile's [preview] section checked, with the defaults filled in."""
    sec = dict(profile.raw.get("preview") or {})
    src = profile.source if hasattr(profile, "source") else profile.name
    bad = set(sec) - PREVIEW_KEYS
    if bad:
        raise ScheduleError(f"{src}: unknown key [preview] {sorted(bad)[0]}; known keys: {', '.join(sorted(PREVIEW_KEYS))}")
    out = dict(DEFAULTS)
    out.update(sec)
    m = out["margin"]
    if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.05 <= m <= 1.0:
        raise ScheduleError(f"{src}: [preview] margin {m!r} must be in [0.05, 1] (the share of the PWM band the plan uses)")
    if out["lead"] not in ("optimal", "none"):
        raise ScheduleError(f"{src}: [preview] lead {out['lead']!r}: use \"optimal\" (start early) or \"none\"")
    w = out["after_weight"]
    if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 10.0:
        raise ScheduleError(f"{src}: [preview] after_weight {w!r} must be in [0, 10]")
    if out["jerk_time_s"] is not None:
        out["jerk_time_s"] = _opt(out, "jerk_time_s", src, "pos")
    if not isinstance(out["feedforward"], bool):
        raise ScheduleError(f"{src}: [preview] feedforward must be true or false")
    for k, kind in ENVELOPE_KEYS.items():
        if k in out:
            out[k] = _opt(out, k, src, kind)
    return out


def envelope(profile, plant=None) -> Envelope:
    """The envelope: the profile's band; the model from [preview] keys, else from `plant` (the nominal
    plant file: its mass + added mass, damping, buoyancy, slopes and lag)."""
    s = settings(profile)
    need = [k for k in ENVELOPE_KEYS if k not in s]
    if need and plant is None:
        raise ScheduleError(f"{profile.name}: [preview] {need[0]} missing and no plant to take it from; give it")
    g = s.get("gain_n_per_us") or [plant.g_l, plant.g_r]
    env = Envelope(
        mass=s.get("mass_kg", plant.mass + plant.added_mass if plant else 0.0),
        buoyancy=s.get("net_buoyancy_n", plant.buoyancy if plant else 0.0),
        d_lin=s.get("linear_damping_n_s_per_m", plant.d_lin if plant else 0.0),
        d_quad=s.get("quadratic_damping_n_s2_per_m2", plant.d_quad if plant else 0.0),
        tau=s.get("time_constant_s", plant.tau if plant else 0.1),
        g_l=g[0], g_r=g[1], u_l=profile.u_l, u_r=profile.u_r, u_cl=profile.u_cl, u_cr=profile.u_cr,
        margin=float(s["margin"]), jerk_time=0.0)
    jt = s["jerk_time_s"] if s["jerk_time_s"] is not None else max(3.0 * env.tau, 2.0 * profile.dt)
    env = Envelope(**{**env.__dict__, "jerk_time": jt})
    for d, name in ((1, "downward"), (-1, "upward")):
        if env.full_force(d) <= 0:
            raise ScheduleError(f"{profile.name}: the thrust envelope has no {name} force left after the net buoyancy "
                                f"{env.buoyancy:g} N; check the model ([preview] or the plant)")
    return env


# --------------------------------------------------------------------------- one move


def move_profile(env: Envelope, dist: float, v_cap: float, h: float) -> np.ndarray:
    """Positions (m, from 0 to |dist|, sampled every h s) of the minimum-time move under the envelope
    with speed at most v_cap, its acceleration averaged over env.jerk_time (a box: jerk-limited)."""
    s = 1 if dist > 0 else -1
    D = abs(dist)
    if D == 0:
        return np.zeros(1)
    f_acc, f_dec = env.force(s), env.force(-s)
    M = env.mass

    def stop(w):   # distance to stop from speed w, decelerating with the opposite thrust plus drag
        n = 64
        ws = np.linspace(0.0, w, n + 1)
        a = (f_dec + env.d_lin * ws + env.d_quad * ws * ws) / M
        return float(np.trapezoid(ws / a, ws)) if w > 0 else 0.0

    x, w, xs = 0.0, 0.0, [0.0]
    phase = 0
    for _ in range(10_000_000):
        if phase == 0 and x + stop(w) >= D:
            phase = 1
        if phase == 0:
            a = (f_acc - env.drag(w)) / M if w < v_cap else 0.0
            w_new = min(w + h * a, v_cap)
        else:
            a = -(f_dec + env.drag(w)) / M
            w_new = w + h * a
            if w_new <= 0:
                break
        x += 0.5 * h * (w + w_new)
        w = w_new
        xs.append(x)
    xs = np.asarray(xs)
    xs = np.append(xs * (D / xs[-1]), D)     # the integration's end error spread over the move
    nb = max(1, int(round(env.jerk_time / h)))
    if nb > 1:   # a moving average of positions = the acceleration averaged over the box
        pad = np.concatenate([np.zeros(nb - 1), xs, np.full(nb - 1, D)])
        xs = np.convolve(pad, np.ones(nb) / nb, mode="valid")
    return s * xs


def raw_at(changes: list[Change], z0: float, t) -> np.ndarray:
    """The raw schedule (steps and ramps) at run times t, starting from depth z0."""
    t = np.asarray(t, dtype=float)
    z = np.full(t.shape, float(z0))
    prev = z0
    for c in changes:
        if c.ramp > 0:
            frac = np.clip((t - c.t + 1e-9) / c.ramp, 0.0, 1.0)
            z = np.where(t + 1e-9 >= c.t, prev + (c.depth - prev) * frac, z)
        else:
            z = np.where(t + 1e-9 >= c.t, c.depth, z)
        prev = c.depth
    return z


@dataclass
class Plan:
    """The generator's output on the control grid: raw set-point z_d and planned r, r', r'' (m)."""

    t: np.ndarray
    z_d: np.ndarray
    r: np.ndarray
    starts: list       # (planned start, change time, planned end) of each move, s
    lead: str
    env: Envelope


def _duration(env, prev, c, h) -> tuple[np.ndarray, float]:
    D = c.depth - prev
    s = 1 if D > 0 else -1
    if c.ramp > 0:
        v_cap = abs(D) / c.ramp
        lim = env.cruise(s)
        if v_cap > lim:
            raise ScheduleError(f"change at t = {c.t:g} s: a ramp of {abs(D):g} m in {c.ramp:g} s is {v_cap:.3f} m/s, "
                                f"faster than the envelope's {lim:.3f} m/s; give ramp_s >= {abs(D) / lim:.1f}")
    else:
        v_cap = env.cruise(s) * 0.999
    xs = move_profile(env, D, v_cap, h)
    return prev + xs, (len(xs) - 1) * h


def check(changes: list[Change], profile, env: Envelope, z0: float | None = None) -> list[Change]:
    """Refuse, in one line, a schedule the vehicle cannot fly: too many items, times not increasing,
    a depth outside the profile's set-point range, a ramp faster or a change sooner than the envelope
    allows (each move must be over before the next change).  Returns the changes."""
    if len(changes) > MAX_ITEMS:
        raise ScheduleError(f"the schedule has {len(changes)} changes, more than the firmware holds ({MAX_ITEMS}); "
                            "split it or merge changes")
    lo, hi = profile.raw["firmware"]["setpoint_range_m"]
    for i, c in enumerate(changes):
        if i and not c.t > changes[i - 1].t:
            raise ScheduleError(f"change {i + 1} at t = {c.t:g} s: times must increase (the one before is at "
                                f"{changes[i - 1].t:g} s); sort the schedule")
        if not lo <= c.depth <= hi:
            raise ScheduleError(f"change {i + 1}: depth {c.depth:g} m outside the profile's [firmware] "
                                f"setpoint_range_m [{lo:g}, {hi:g}]; give a depth inside it")
    h = profile.dt / 20.0
    prev = changes[0].depth if z0 is None else z0
    for i, c in enumerate(changes):
        _, dur = _duration(env, prev, c, h)
        nxt = changes[i + 1].t if i + 1 < len(changes) else math.inf
        if c.t + max(dur, c.ramp) > nxt + 1e-9:
            raise ScheduleError(f"change {i + 2} at t = {nxt:g} s: the move of change {i + 1} "
                                f"({prev:g} -> {c.depth:g} m at t = {c.t:g} s) takes {max(dur, c.ramp):.1f} s under the "
                                f"thrust envelope; schedule it at t >= {c.t + max(dur, c.ramp):.1f} s")
        prev = c.depth
    return changes


def plan(changes: list[Change], profile, env: Envelope, z0: float, duration: float, lead: str = "optimal",
         after_weight: float = 2.0) -> Plan:
    """The planned reference on the control grid t_k = k dt, k = 0 .. duration/dt - 1 (run time).

    lead = "optimal": each move starts by the lead minimising the squared error of r against the raw
    set-point, the error after the change weighted `after_weight` (2: it counts in the whole run and
    again in a window that starts at the change, as E2's T1-T3), plus the thruster lag; "none": at
    the change."""
    check(changes, profile, env, z0)
    dt = profile.dt
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    h = dt / 20.0
    zd = raw_at(changes, z0, t)
    r = np.full(n, float(z0))
    starts = []
    prev, free_from = float(z0), 0.0         # the depth the plan sits at, and the time it got there
    for i, c in enumerate(changes):
        if c.depth == prev and c.ramp == 0:
            continue
        xs, dur = _duration(env, prev, c, h)
        tf = np.arange(len(xs)) * h
        earliest = max(free_from, 0.0)
        if lead == "none":
            t0 = c.t
        else:    # the start minimising the squared error of the move against the raw set-point
            fine_t = np.arange(-dur - 2.0, dur + c.ramp + 2.0, h)
            raw = raw_at([Change(0.0, c.depth, c.ramp)], prev, fine_t)
            best, t0 = math.inf, c.t
            for lag in np.arange(0.0, dur + 1e-9, dt / 4):   # start `lag` s before the change
                pos = np.interp(fine_t, tf - lag, xs, left=prev, right=c.depth)
                sq = (pos - raw) ** 2
                cost = float(np.sum(sq[fine_t < 0]) + after_weight * np.sum(sq[fine_t >= 0]))
                if cost < best:
                    best, t0 = cost, c.t - lag
            t0 = t0 - env.tau      # the thrust follows the command a lag later
            t0 = max(t0, earliest)
        seg = (t >= t0 - 1e-12)
        r = np.where(seg, np.interp(t - t0, tf, xs, left=prev, right=c.depth), r)
        starts.append((float(t0), c.t, float(t0 + dur)))
        prev, free_from = c.depth, t0 + dur
    return Plan(t, zd, r, starts, lead, env)


# --------------------------------------------------------------------------- through the law's front end


def feed(profile, r_plan: np.ndarray, r_start: float | None = None) -> np.ndarray:
    """The set-point input sequence that makes the law's shaping filter (front.py "RF": r'' = wn^2 (z_d
    - r) - 2 wn r', r' += dt r'', r += dt r') produce r_plan exactly, from rest at r_start (default
    r_plan[0]); with shaping = "step" the plan itself."""
    if profile.reference_shaping == "step":
        return np.asarray(r_plan, dtype=float).copy()
    wn, dt = profile.reference_wn, profile.dt
    r0 = float(r_plan[0] if r_start is None else r_start)
    r10 = 0.0
    out = np.empty(len(r_plan))
    for k, p in enumerate(r_plan):
        r1n = (p - r0) / dt
        r2 = (r1n - r10) / dt
        out[k] = r0 + (r2 + 2.0 * wn * r10) / (wn * wn)
        r0, r10 = r0 + dt * r1n, r1n
    return out


def preview_profile(profile, env: Envelope):
    """The profile the laws fly a plan with: [extensions] feedforward on with the envelope's nominal
    inverse ((m + m_a) r'' + d_l r') / g_r where the profile does not set its own model."""
    if not settings(profile)["feedforward"] or profile.ext["feedforward"]:
        return profile
    return profile.with_changes(extensions={"feedforward": True, "ff_mass_kg": env.mass,
                                            "ff_damping_n_s_per_m": env.d_lin, "ff_gain_n_per_us": env.g_r})


@dataclass
class Preview:
    """What host.sim.simulate takes: the raw set-point to record and the law's input, per control period."""

    z_d: np.ndarray
    command: np.ndarray
    plan: Plan | None


def make_preview(changes: list[Change], profile, plant, z0: float, duration: float, known: bool = True,
                 env: Envelope | None = None) -> Preview:
    """The schedule known ahead (the plan fed through the front end) or not (the raw schedule)."""
    env = env or envelope(profile, plant)
    if not known:
        check(changes, profile, env, z0)
        n = int(round(duration / profile.dt))
        zd = raw_at(changes, z0, np.arange(n) * profile.dt)
        return Preview(zd, zd.copy(), None)
    st = settings(profile)
    p = plan(changes, profile, env, z0, duration, lead=st["lead"], after_weight=st["after_weight"])
    return Preview(p.z_d, feed(profile, p.r, z0), p)


def profile_schedule(profile) -> list[Change] | None:
    """The profile's own schedule ([preview] schedule = [[t, depth], [t, depth, ramp], ...]), if any."""
    s = settings(profile)
    if "schedule" not in s:
        return None
    return from_pairs(s["schedule"], f"{profile.name}: [preview] schedule")


def cli_changes(schedule_file: str | None, setpoint: str | None, profile, preview: bool):
    """The schedule a command line gives: --schedule FILE, else --setpoint pairs, else the profile's
    [preview] schedule; None when none of them asks for this path (no --schedule, no --preview, no
    profile schedule: the run is today's, unchanged)."""
    from host.sim import parse_setpoint

    if schedule_file:
        if setpoint is not None:
            raise ScheduleError("--schedule and --setpoint both given; give one of them")
        return load_schedule(schedule_file)
    if setpoint is None:
        own = profile_schedule(profile)
        if own is not None:
            return own
    if not preview:
        return None
    return from_pairs(parse_setpoint(setpoint if setpoint is not None else "0.65"))
