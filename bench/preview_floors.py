"""Oracle floors of E2 on a plant (default: the default plant, paper_vehicle) and the preview's ratio to them.

    .venv/bin/python bench/preview_floors.py [--plant paper_vehicle] [--profile paper] [--windows all,T1]

The oracle knows everything ahead: the schedule, the plant, its disturbance, slope variation and the
sensor's noise sequence (the plant's seed).  Its floor is the least RMSE of the metric (measured depth -
raw set-point at the 2 Hz telemetry samples, host/metrics.py) over command sequences inside the
profile's PWM band.  Found by direct multiple shooting on host.plant's own equations (its RK4 with its
substeps; the slopes and the disturbance at every stage time from the plant's seed), CasADi + IPOPT,
the dead-zone edges and |w| rounded over 0.5 µs / 1 mm/s for the solver's derivatives, started from
the PID's run with the preview; every optimum is then replayed open loop through host.sim.simulate
(the real Plant, dead-zone, sensor and noise) and the replay's figure is the one printed.  "all" is
the whole-run optimum (its T1-T3 are the windows of that one run); a window's own optimum (--windows
T1) can also pre-position for it alone.  No warm-up: the oracle starts at rest at 0.5 m; the laws'
runs (E2 with the schedule known, host.preview) have the experiments' 120 s warm-up.  Minutes.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.profile import load_profile  # noqa: E402
from codegen.reference import StepOut  # noqa: E402
from host import preview as pv  # noqa: E402
from host.experiments import E2_SCHEDULE, E2_WINDOWS, WARMUP_S  # noqa: E402
from host.metrics import telemetry_indices, window_metrics  # noqa: E402
from host.plant import Plant, load_plant  # noqa: E402
from host.sim import setpoint_at, simulate  # noqa: E402

WINDOWS = {"T1": E2_WINDOWS[0][:2], "T2": E2_WINDOWS[1][:2], "T3": E2_WINDOWS[2][:2], "all": (0.0, 267.0)}
SMOOTH = 0.5


class OpenLoop:
    """A 'controller' that plays a command sequence (the optimum, replayed through the real loop)."""

    name = "oracle"

    def __init__(self, u, neutral):
        self.u, self.neutral = u, neutral

    def init(self):
        return 0

    def step(self, k, z_meas, z_d):
        u = float(self.u[min(k, len(self.u) - 1)])
        return k + 1, StepOut(0, 0, 0, 0, 0, u, u, self.neutral + u, 0, 0, z_meas, z_d)


def stage_params(pl: Plant, tk: np.ndarray, dt: float) -> np.ndarray:
    """(9 x substeps, intervals): the slopes g_l, g_r and the disturbance at each RK4 stage time
    (t, t + h/2, t + h of every substep) of every control period, as host.plant computes them."""
    p = pl.p
    n = p.substeps
    h = dt / n
    wv = 2.0 * math.pi / p.gain_period
    rows = []
    for j in range(n):
        for off in (0.0, 0.5 * h, h):
            t = tk + j * h + off
            rows += [p.g_l * (1.0 + p.gain_var * np.sin(wv * t + pl._phase_l)),
                     p.g_r * (1.0 + p.gain_var * np.sin(wv * t + pl._phase_r)),
                     p.dist * np.sin(2.0 * math.pi * t / p.dist_period + pl._phase_d)]
    return np.array(rows)


def interval_function(plant, dt: float):
    """One control period of host.plant's RK4 (its substeps) as a CasADi function of the state, the
    command and the stage parameters; the dead-zone edges and |w| rounded over SMOOTH µs / 1 mm/s
    so that the solver has derivatives (the replay has the plant's own)."""
    import casadi as ca

    p = plant
    x, u, par = ca.SX.sym("x", 3), ca.SX.sym("u"), ca.SX.sym("par", 9 * p.substeps)
    sm = SMOOTH

    def f(z, w, v, gl, gr, d):
        thrust = gr * sm * ca.log1p(ca.exp((v - p.u_r) / sm)) - gl * sm * ca.log1p(ca.exp((p.u_l - v) / sm))
        force = thrust - p.d_lin * w - p.d_quad * w * ca.sqrt(w * w + 1e-6) - p.buoyancy + d
        return ca.vertcat(w, force / (p.mass + p.added_mass), (u - v) / p.tau)

    h = dt / p.substeps
    y = x
    for j in range(p.substeps):
        q = [par[9 * j + 3 * s: 9 * j + 3 * s + 3] for s in range(3)]
        k1 = f(y[0], y[1], y[2], *ca.vertsplit(q[0]))
        m = y + h / 2 * k1
        k2 = f(m[0], m[1], m[2], *ca.vertsplit(q[1]))
        m = y + h / 2 * k2
        k3 = f(m[0], m[1], m[2], *ca.vertsplit(q[1]))
        m = y + h * k3
        k4 = f(m[0], m[1], m[2], *ca.vertsplit(q[2]))
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u, par], [y])


def solve(plant, prof, window, init_run, noise, max_iter, smooth=(0.5,)):
    """The oracle optimum for one window (direct multiple shooting, CasADi + IPOPT), the dead-zone's
    rounding taken down through `smooth` (each solve started from the one before): (u, the solver's
    RMSE of every window)."""
    global SMOOTH
    run = dict(init_run)
    for sm in smooth:
        SMOOTH = sm
        u, x, figs = _solve_once(plant, prof, window, run, noise, max_iter)
        print(f"  {window}: rounding {sm:g} µs: solver " + ", ".join(f"{k} {v * 100:.2f}" for k, v in figs.items())
              + " cm", flush=True)
        run = {"z": x[0], "w": x[1], "v": x[2], "u": u}
    return u, figs


def _solve_once(plant, prof, window, init_run, noise, max_iter):
    import casadi as ca

    a, b = WINDOWS[window]
    dt = prof.dt
    n = int(round(b / dt)) + 1
    pl = Plant(plant, z0=0.5)
    tk = np.arange(n) * dt
    idx = telemetry_indices(tk, a, b)
    zd = np.array([setpoint_at(E2_SCHEDULE, t) for t in tk])
    F = interval_function(plant, dt).map(n - 1)
    P = stage_params(pl, tk[:-1], dt)
    opti = ca.Opti()
    X = opti.variable(3, n)
    U = opti.variable(1, n)
    opti.subject_to(X[:, 0] == np.array([0.5, 0.0, 0.0]))
    opti.subject_to(X[:, 1:] == F(X[:, :-1], U[:, :-1], P))
    opti.subject_to(opti.bounded(prof.u_cl, U, prof.u_cr))
    e = X[0, idx.tolist()] + (noise[idx] - zd[idx]).reshape(1, -1)
    opti.minimize(ca.sumsqr(e) / len(idx))
    opti.set_initial(X, np.stack([init_run["z"][:n], init_run["w"][:n], init_run["v"][:n]]))
    opti.set_initial(U, np.clip(init_run["u"][:n], prof.u_cl, prof.u_cr).reshape(1, -1))
    opti.solver("ipopt", {"print_time": False}, {"max_iter": max_iter, "print_level": 0, "tol": 1e-10,
                                                 "acceptable_tol": 1e-8})
    try:
        sol = opti.solve()
        u, x = np.asarray(sol.value(U)).ravel(), np.asarray(sol.value(X))
        status = "solved"
    except RuntimeError:       # not converged in max_iter: the iterate is still a command sequence
        u, x = np.asarray(opti.debug.value(U)).ravel(), np.asarray(opti.debug.value(X))
        status = "not converged (max_iter)"
    print(f"  {window}: IPOPT {status}", flush=True)
    figs = {}
    for w, (wa, wb) in WINDOWS.items():
        if wb <= b + 1e-9:
            j = telemetry_indices(tk, wa, wb)
            figs[w] = float(np.sqrt(np.mean((x[0, j] + noise[j] - zd[j]) ** 2)))
    return u, x, figs


def replay(plant, prof, u) -> dict:
    """The command sequence played open loop through host.sim.simulate (the real Plant, sensor and noise):
    the metric of every window of that one run."""
    r = simulate(prof, plant, OpenLoop(u, prof.neutral_us), 0.5, E2_SCHEDULE, 267.0)
    return {w: window_metrics(r, a, b)["rmse_m"] for w, (a, b) in WINDOWS.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", default="paper_vehicle")
    ap.add_argument("--profile", default="paper", help="the PWM band (and the PID)")
    ap.add_argument("--windows", default="all", help="whose optimum to solve: all (the whole run), T1, T2, T3")
    ap.add_argument("--max-iter", type=int, default=500, help="IPOPT iterations per solve")
    ap.add_argument("--smooth", default="0.5", help="the dead-zone edges' rounding (µs), solve after solve, e.g. 0.5,0.05")
    a = ap.parse_args()
    plant, prof = load_plant(a.plant), load_profile(a.profile)
    # the laws with the schedule known (E2, 120 s warm-up, as `experiments --preview`)
    laws = {}
    for label, pname, ctl in (("PID", a.profile, "pid"), ("extended ABC", "robust", "abc")):
        p = load_profile(pname)
        env = pv.envelope(p, plant)
        pre = pv.make_preview(pv.from_pairs(E2_SCHEDULE), p, plant, 0.5, 267.0, env=env)
        r = simulate(pv.preview_profile(p, env), plant, ctl, 0.5, E2_SCHEDULE, 267.0, warmup=WARMUP_S, preview=pre)
        laws[label] = {w: window_metrics(r, *WINDOWS[w])["rmse_m"] for w in WINDOWS}
    # the start: the PID with the preview from rest (no warm-up), its states recorded each period
    p = load_profile(a.profile)
    env = pv.envelope(p, plant)
    pre = pv.make_preview(pv.from_pairs(E2_SCHEDULE), p, plant, 0.5, 267.0, env=env)
    pprof = pv.preview_profile(p, env)
    from codegen.reference import make_controller

    ctl = make_controller("pid", pprof)
    pl = Plant(plant, z0=0.5)
    n = int(round(267.0 / p.dt)) + 1
    rec = {k: np.empty(n) for k in ("z", "w", "v", "u")}
    st = ctl.init()
    for k in range(n):
        rec["z"][k], rec["w"][k], rec["v"][k] = pl.z, pl.w, pl.v
        st, out = ctl.step(st, pl.measure(), float(pre.command[min(k, n - 2)]))
        rec["u"][k] = out.u
        pl.advance(out.u, p.dt)
    zero = simulate(prof, plant, OpenLoop(np.zeros(n), prof.neutral_us), 0.5, E2_SCHEDULE, 267.0)
    noise = np.zeros(n)
    noise[:len(zero.t)] = zero.z_meas - zero.z      # the sensor's noise and rounding at each period
    floors = {}
    for w in [x.strip() for x in a.windows.split(",")]:
        t0 = time.time()
        u, figs = solve(plant, prof, w, rec, noise, a.max_iter, tuple(float(x) for x in a.smooth.split(",")))
        floors[w] = (figs, replay(plant, prof, np.concatenate([u, np.full(max(0, n - len(u)), u[-1])])))
        print(f"{w} optimum, replayed open loop through host.plant: " + ", ".join(
            f"{k} {v * 100:.2f}" for k, v in floors[w][1].items()) + f" cm ({time.time() - t0:.0f} s)", flush=True)
    print()
    print("Each window of the optimum solved for --windows (\"all\": the whole run's), as the solver computes it "
          "and as its open-loop replay through host.plant measures it; the laws' E2 with the schedule known, and "
          "their ratios to the solver's and to the replay's figure.")
    print("| window | oracle (solver) cm | oracle (replay) cm | " + " | ".join(
        f"{k} known cm | ratio (solver) | ratio (replay)" for k in laws) + " |")
    print("|---|---|---|" + "---|---|---|" * len(laws))
    key = "all" if "all" in floors else next(iter(floors))
    figs, rep = floors[key]
    for w in WINDOWS:
        if w not in figs:
            continue
        cells = " | ".join(f"{laws[k][w] * 100:.2f} | {laws[k][w] / figs[w]:.2f} | {laws[k][w] / rep[w]:.2f}"
                           for k in laws)
        print(f"| {w} | {figs[w] * 100:.2f} | {rep[w] * 100:.2f} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
