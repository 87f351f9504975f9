"""Lockstep verification (SIL): the Python twin against the generated C, every signal, every step.

The twin, and how two values of a field are compared, are the variant object's
(codegen/variants.py): the fixed-point twin and LSB, or the float32 twin, where "LSB" means
one float32 ulp and equality is bit equality.

Inputs come from closed-loop runs (the C controller drives a randomised plant: mass,
buoyancy, slopes, lag, disturbance, sensor noise and seed drawn per run; random set-point
sequences) and from adversarial sequences (depth at and beyond the sensor's range limits,
jumps between them, long saturation, a sensor stuck at one value).  Every implementation
receives identical integer inputs; after every step every field of the state is compared.
The profile's tunable gains ([tunable]) are set inside their boxes at each run's start and at
random steps, and values outside the boxes (NaN, inf, beyond an end) are offered too, on every
column alike (a draw stream of its own from the seed; docs/model.md, "Tunable gains").

With target="arm" the generated C built for the Cortex-M4 (host.pil, run on an emulated
core) is a third column in the same loop, and the result carries its instructions per step
and stack high-water.
"""
from __future__ import annotations

import random
import statistics
import sys
from dataclasses import dataclass, field

from codegen.profile import Profile
from codegen.variants import variant_for

from .plant import Plant, load_plant


@dataclass
class Mismatch:
    run: str
    step: int
    signal: str
    values: dict
    inputs: list


@dataclass
class VerifyResult:
    target: str
    steps: int
    runs: int
    max_lsb_diff: int
    saturation_events: int
    signals: list
    mismatch: Mismatch | None = None
    input_clamps: int = 0
    run_names: list = field(default_factory=list)
    instructions_per_step: dict | None = None   # target "arm": min/median/max per step on the Cortex-M4
    stack_bytes: int | None = None              # target "arm": stack high-water over the whole run
    cycles_per_step: dict | None = None         # target "arm": the cycle estimate (host/pil/cycles.py)
    cycles_per_step_flash: dict | None = None   # the same with 5 flash wait states on every taken branch
    gain_changes: int = 0                       # tunable gains set inside the box (at run starts and under way)
    gain_refusals: int = 0                      # values outside the box (or NaN, inf) that every column refused

    def as_json(self) -> dict:
        out = {"target": self.target, "steps": self.steps, "runs": self.runs, "max_lsb_diff": self.max_lsb_diff,
               "saturation_events": self.saturation_events, "signals": self.signals,
               "input_clamps": self.input_clamps, "gain_changes": self.gain_changes,
               "gain_refusals": self.gain_refusals}
        if self.mismatch:
            m = self.mismatch
            out["mismatch"] = {"run": m.run, "step": m.step, "signal": m.signal, "values": m.values,
                               "inputs": m.inputs}
        if self.instructions_per_step is not None:
            out["instructions_per_step"] = self.instructions_per_step
            out["stack_bytes"] = self.stack_bytes
        if self.cycles_per_step is not None:
            out["cycles_per_step"] = self.cycles_per_step
            out["cycles_per_step_flash"] = self.cycles_per_step_flash
        return out


def _shown(variant, key: str, twin_state, c_states: list) -> dict:
    """Every column's value of a mismatching signal (twin first, then each (label, C state)),
    as plain numbers (the variant says how: integers, or floats for the f32 variant)."""
    return {variant.twin_label: variant.plain(getattr(twin_state, key)),
            **{label: variant.plain(getattr(st, key)) for label, st in c_states}}


def random_plant(rng: random.Random):
    base = load_plant()
    v = base.raw["vehicle"]
    return base.with_changes(
        vehicle={"mass_kg": v["mass_kg"] * rng.uniform(0.7, 1.6), "added_mass_kg": v["added_mass_kg"] * rng.uniform(0.6, 1.6),
                 "net_buoyancy_n": rng.uniform(-0.5, 1.1)},
        thruster={"time_constant_s": rng.uniform(0.03, 0.25),
                  "gain_n_per_us": [0.05 * rng.uniform(0.7, 1.3), 0.06 * rng.uniform(0.7, 1.3)]},
        sensor={"noise_m": rng.choice([0.0, 0.001, 0.002, 0.005])},
        environment={"disturbance_n": rng.uniform(0.0, 0.5), "disturbance_period_s": rng.uniform(10, 80),
                     "seed": rng.randrange(1 << 30)},
    )


def closed_loop_inputs(profile: Profile, rng: random.Random, n: int):
    """Generator of (z_um, zd_um) from a closed loop with a random plant; send() it the PWM of each step."""
    pl = Plant(random_plant(rng), z0=rng.uniform(0.0, 3.0))
    zd = rng.uniform(0.2, 3.0)
    next_change = rng.randint(100, 1500)
    k = 0
    while k < n:
        if k == next_change:
            zd = rng.uniform(0.0, 4.0)
            next_change += rng.randint(100, 1500)
        z_um, zd_um = int(round(pl.measure() * 1e6)), int(round(zd * 1e6))
        pwm = yield z_um, zd_um
        pl.advance(float(pwm - profile.neutral_us), profile.dt)
        k += 1


def adversarial_inputs(profile: Profile, rng: random.Random, n: int):
    """Depth at/beyond the range limits, jumps, long saturation, stuck sensor; set-point extremes."""
    lo, hi = (int(x * 1e6) for x in profile.depth_range_m)
    span = hi - lo
    patterns = ["jumps", "limits", "beyond", "stuck", "ramp", "noise", "setpoint_flip"]
    k, j = 0, rng.randrange(len(patterns))
    per = max(50, n // len(patterns))
    while k < n:
        pat = patterns[j % len(patterns)]  # every pattern in turn
        j += 1
        length = min(n - k, rng.randint(per // 2, per))
        z0 = rng.randint(lo, hi)
        for i in range(length):
            if pat == "jumps":
                z = rng.choice([lo, hi]) if rng.random() < 0.3 else z0
                zd = rng.choice([lo, hi])
            elif pat == "limits":
                z, zd = (hi, lo) if (i // 200) % 2 else (lo, hi)
            elif pat == "beyond":
                z = rng.choice([lo - 5_000_000, hi + 5_000_000, -2**31, 2**31 - 1])
                zd = rng.choice([lo - 1, hi + 1, 2**31 - 1, -2**31])
            elif pat == "stuck":
                z, zd = z0, rng.randint(lo, hi) if i == 0 else zd
            elif pat == "ramp":
                z, zd = lo + (span * i) // max(1, length), hi - (span * i) // max(1, length)
            elif pat == "noise":
                z, zd = max(lo, min(hi, z0 + rng.randint(-20000, 20000))), z0
            else:
                z, zd = z0, lo if i % 2 else hi
            yield z, zd
            k += 1


def _arm_column(profile: Profile, design):
    """The generated C on the emulated Cortex-M4 (host.pil), sharing the host build's design."""
    from .pil import ArmController

    arm = ArmController(profile, fd=design)
    arm.reset_counts()
    return arm


TARGETS = ("host", "arm")
#: a run changes a tunable gain at a step with this probability (plus once at its start)
GAIN_CHANGE_P = 1 / 150


def draw_gain(rng: random.Random, t) -> float:
    """A value inside the box of tunable `t`: an end of the box one time in five, else uniform."""
    r = rng.random()
    if r < 0.1:
        return t.lo
    if r < 0.2:
        return t.hi
    return rng.uniform(t.lo, t.hi)


def draw_outside(rng: random.Random, t) -> float:
    """A value every implementation must refuse: NaN, +-inf, or at least 1 % (and 1e-6) outside the box."""
    w = max(t.hi - t.lo, abs(t.hi), 1e-6)
    return rng.choice([float("nan"), float("inf"), float("-inf"),
                       t.lo - (0.01 + rng.random()) * w - 1e-6, t.hi + (0.01 + rng.random()) * w + 1e-6])


def _set_gain(columns, twin, sts, sp, idx: int, value: float):
    """abc_tunable_set on every column and the twin: (accepted by each, states)."""
    oks, out = [], []
    for (_, impl), st in zip(columns, sts):
        ok, st = impl.tunable_set(st, idx, value)
        oks.append(ok)
        out.append(st)
    ok, sp = twin.tunable_set(sp, idx, value)
    return [ok] + oks, out, sp


def verify(profile: Profile, steps: int, runs: int | None = None, seed: int = 1, sanitize: str = "none",
           target: str = "host", progress: bool = False) -> VerifyResult:
    """Run the lockstep for `steps` steps in all, over closed-loop and adversarial runs.

    target "host": the Python twin against the generated C built for the host; "arm": the
    same with a third column, the generated C built for the Cortex-M4 and run on the emulated
    core (host.pil), whose instructions per step and stack high-water go into the result.
    The closed loop is driven by the host C's PWM; every column gets identical inputs."""
    from .cbuild import CController

    if target not in TARGETS:
        raise ValueError(f"verify target {target!r}: use one of {', '.join(TARGETS)}")
    c = CController(profile, sanitize)
    twin = c.variant.twin(profile, c.d)
    twin_label = c.variant.twin_label
    columns = [("c_host", c)]
    if target == "arm":
        columns.append(("c_arm", _arm_column(profile, c.d)))
    rng = random.Random(seed)
    grng = random.Random(f"gains/{seed}")   # the gain draws: their own stream, so the inputs stay the same
    tun = twin.tunables
    changes = refusals = 0
    runs = min(runs or max(2, min(40, steps // 2000)), steps)   # never more runs than steps
    per = max(1, steps // runs)
    n_adv = max(1, runs // 4)
    total, sat, clamps = 0, 0, 0
    names = []
    mismatch, max_diff, runs_done = None, 0, runs
    for ri in range(runs):
        n = per if ri < runs - 1 else steps - per * (runs - 1)
        adversarial = ri >= runs - n_adv
        name = f"{'adversarial' if adversarial else 'closed-loop'}#{ri}"
        names.append(name)
        sts, sp = [impl.init() for _, impl in columns], twin.init()
        gen = adversarial_inputs(profile, rng, n) if adversarial else closed_loop_inputs(profile, rng, n)
        history: list = []
        k = 0
        try:
            zin = next(gen)
            while True:
                if tun and (k == 0 or grng.random() < GAIN_CHANGE_P):
                    # a gain inside its box (every column and the twin accept it and stay in step), and
                    # now and then one outside it first (every one refuses it and nothing changes)
                    idx = grng.randrange(len(tun))
                    probes = [(draw_outside(grng, tun[idx]), False)] if grng.random() < 0.25 else []
                    for value, want in probes + [(draw_gain(grng, tun[idx]), True)]:
                        oks, sts, sp = _set_gain(columns, twin, sts, sp, idx, value)
                        if any(ok != want for ok in oks):
                            labels = [twin_label] + [label for label, _ in columns]
                            mismatch = Mismatch(name, k, f"tunable_set({tun[idx].param}, {value!r})",
                                                dict(zip(labels, oks)), list(history))
                            max_diff = 1
                            raise StopIteration
                        changes += want
                        refusals += not want
                history.append(zin)
                history = history[-5:]
                sts = [impl.step(st, *zin) for (_, impl), st in zip(columns, sts)]
                sp = twin.step(sp, *zin)
                got = [impl.to_fstate(st) for (_, impl), st in zip(columns, sts)]
                if any(a != sp for a in got):
                    mismatch, max_diff = _first_difference(profile, name, k, sp, columns, got, history)
                    break
                k += 1
                zin = gen.send(got[0].pwm) if not adversarial else next(gen)
        except StopIteration:
            pass
        if mismatch:
            total += k + 1
            runs_done = ri + 1
            break
        total += k
        sat += sp.sat_events
        clamps += sp.input_clamps
        if progress:
            sys.stderr.write(f"\rverify{'' if target == 'host' else ' --target ' + target}: run {ri + 1}/{runs}, "
                             f"{total} steps")
            sys.stderr.flush()
    if progress and not mismatch:
        sys.stderr.write("\n")
    if mismatch:
        # as before: the saturation events of the run that failed, the clamps of the runs before it
        res = VerifyResult(target, total, runs_done, max_diff, sp.sat_events, list(sp.as_dict()), mismatch,
                           clamps, names)
    else:
        # no mismatch: every signal equal at every step, so the largest difference is 0 LSB
        res = VerifyResult(target, total, runs, 0, sat, list(type(sp).__dataclass_fields__), None, clamps, names)
    res.gain_changes, res.gain_refusals = changes, refusals
    if target == "arm":
        arm = columns[1][1]
        counts = arm.step_instructions or [0]
        res.instructions_per_step = _spread(counts)
        if arm.step_cycles:
            res.cycles_per_step = _spread([c for c, _ in arm.step_cycles])
            res.cycles_per_step_flash = _spread([c for _, c in arm.step_cycles])
        res.stack_bytes = arm.stack_bytes
    return res


def _spread(xs: list) -> dict:
    return {"min": min(xs), "median": int(statistics.median_low(xs)), "max": max(xs)}


def _first_difference(profile: Profile, run: str, step: int, twin_state, columns, got, history):
    """(Mismatch, largest difference between any two columns) of the first field, in state order,
    where the twin and the C columns do not all agree."""
    dt = twin_state.as_dict()
    dc = [a.as_dict() for a in got]
    for key in dt:
        if any(d[key] != dt[key] for d in dc):
            states = [twin_state] + list(got)
            vals = [getattr(s, key) for s in states]
            v = variant_for(profile)
            diff = max(v.diff(x, y) for i, x in enumerate(vals) for y in vals[i + 1:])
            shown = _shown(v, key, twin_state, [(label, a) for (label, _), a in zip(columns, got)])
            return Mismatch(run, step, key, shown, list(history)), diff
    raise AssertionError("states differ but no field does")
