"""Oracle floors of E2 on a plant (default: the default plant, paper_vehicle) and the preview's ratio to them.

    .venv/bin/python bench/preview_floors.py [--plant paper_vehicle] [--profile paper] [--windows T1,T2,T3,all]

The floor of a window is the least RMSE of the metric (measured depth - raw set-point at the 2 Hz
telemetry samples of the window, host/metrics.py) that any command sequence inside the profile's PWM
band can give when the whole schedule, the plant and its disturbance are known ahead (the oracle).
It is found by direct multiple shooting on host.plant's own equations (the same RK4 with the same
substeps, slopes and disturbance of the plant's seed; scipy.optimize.least_squares with a sparse
Jacobian: the states at every control period and the commands are the unknowns, the shooting defects
weighted residuals), started from the PID's run with the preview; the optimum is then replayed open
loop through host.sim.simulate (the real Plant, its sensor model and noise) and that replay's RMSE is
the figure printed.  Each window is its own optimum (the horizon from t = 0 to its end), as is "all".
Then E2 with the schedule known (host.preview) for the PID and the extended ABC (profile robust),
each window's RMSE and its ratio to the floor.  No warm-up: the oracle starts at rest at 0.5 m; the
laws' runs have the experiments' 120 s warm-up.  Takes minutes (four solves of up to 5,340 periods).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.profile import load_profile  # noqa: E402
from codegen.reference import StepOut  # noqa: E402
from host import preview as pv  # noqa: E402
from host.experiments import E2_SCHEDULE, E2_WINDOWS, WARMUP_S  # noqa: E402
from host.metrics import telemetry_indices, window_metrics  # noqa: E402
from host.plant import Plant, load_plant  # noqa: E402
from host.sim import setpoint_at, simulate  # noqa: E402

WINDOWS = {"T1": E2_WINDOWS[0][:2], "T2": E2_WINDOWS[1][:2], "T3": E2_WINDOWS[2][:2], "all": (0.0, 267.0)}
DEFECT_WEIGHT = 1e2
XSCALE = 1.0
VERB = 1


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


def dynamics(pl: Plant, t, z, w, v, u):
    """host.plant.Plant._deriv on arrays (below the surface; the runs here stay deep)."""
    p = pl.p
    wv = 2.0 * math.pi / p.gain_period
    g_l = p.g_l * (1.0 + p.gain_var * np.sin(wv * t + pl._phase_l))
    g_r = p.g_r * (1.0 + p.gain_var * np.sin(wv * t + pl._phase_r))
    thrust = np.where(v > p.u_r, g_r * (v - p.u_r), np.where(v < p.u_l, g_l * (v - p.u_l), 0.0))
    dist = p.dist * np.sin(2.0 * math.pi * t / p.dist_period + pl._phase_d)
    f = thrust - p.d_lin * w - p.d_quad * w * np.abs(w) - p.buoyancy + dist
    return w, f / (p.mass + p.added_mass), (u - v) / p.tau


def shoot(pl: Plant, t0, x, u, dt):
    """One control period of RK4 from every node at once (substeps as host.plant)."""
    n = pl.p.substeps
    h = dt / n
    z, w, v = x
    t = t0.copy()
    for _ in range(n):
        k1 = dynamics(pl, t, z, w, v, u)
        k2 = dynamics(pl, t + h / 2, z + h / 2 * k1[0], w + h / 2 * k1[1], v + h / 2 * k1[2], u)
        k3 = dynamics(pl, t + h / 2, z + h / 2 * k2[0], w + h / 2 * k2[1], v + h / 2 * k2[2], u)
        k4 = dynamics(pl, t + h, z + h * k3[0], w + h * k3[1], v + h * k3[2], u)
        z = z + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        w = w + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        v = v + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        t = t + h
    return z, w, v


def solve(plant, prof, window, init_run, noise, max_nfev):
    """The oracle optimum for one window: (u sequence, the solver's RMSE)."""
    a, b = WINDOWS[window]
    dt = prof.dt
    n = int(round(b / dt)) + 1
    pl = Plant(plant, z0=0.5)
    tk = np.arange(n) * dt
    idx = telemetry_indices(tk, a, b)
    zd = np.array([setpoint_at(E2_SCHEDULE, t) for t in tk])
    x0 = np.stack([init_run["z"][:n], init_run["w"][:n], init_run["v"][:n]])
    u0 = init_run["u"][:n]

    def unpack(y):
        return y[:3 * n].reshape(3, n), y[3 * n:]

    def resid(y):
        x, u = unpack(y)
        nz, nw, nv = shoot(pl, tk[:-1], x[:, :-1], u[:-1], dt)
        d = np.concatenate([[x[0, 0] - 0.5, x[1, 0], x[2, 0]],
                            (x[0, 1:] - nz) * 10.0, x[1, 1:] - nw, (x[2, 1:] - nv) * 1e-3]) * DEFECT_WEIGHT
        e = (x[0, idx] + noise[idx] - zd[idx]) / math.sqrt(len(idx))
        return np.concatenate([d, e])

    m = 3 + 3 * (n - 1) + len(idx)
    S = lil_matrix((m, 4 * n), dtype=np.int8)
    for s in range(3):
        S[s, s * n] = 1
    for k in range(n - 1):
        for s in range(3):
            row = 3 + s * (n - 1) + k
            for q in range(3):
                S[row, q * n + k] = 1
            S[row, s * n + k + 1] = 1
            S[row, 3 * n + k] = 1
    for j, i in enumerate(idx):
        S[3 + 3 * (n - 1) + j, i] = 1
    lo = np.concatenate([np.full(3 * n, -np.inf), np.full(n, prof.u_cl)])
    hi = np.concatenate([np.full(3 * n, np.inf), np.full(n, prof.u_cr)])
    y0 = np.clip(np.concatenate([x0.ravel(), u0]), lo + 1e-9, hi - 1e-9)
    sol = least_squares(resid, y0, jac_sparsity=S.tocsr(), bounds=(lo, hi), method="trf", x_scale=XSCALE, verbose=VERB,
                        max_nfev=max_nfev, tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 20000}, xtol=1e-15, ftol=1e-12, gtol=1e-10)
    x, u = unpack(sol.x)
    print(f"  {window}: least_squares {sol.nfev} evaluations, status {sol.status} ({sol.message})", flush=True)
    e = x[0, idx] + noise[idx] - zd[idx]
    return u, float(np.sqrt(np.mean(e ** 2)))


def replay(plant, prof, u, window) -> float:
    a, b = WINDOWS[window]
    r = simulate(prof, plant, OpenLoop(u, prof.neutral_us), 0.5, E2_SCHEDULE, 267.0)
    return window_metrics(r, a, b)["rmse_m"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", default="paper_vehicle")
    ap.add_argument("--profile", default="paper", help="the PWM band (and the PID)")
    ap.add_argument("--windows", default="T1,T2,T3,all")
    ap.add_argument("--max-nfev", type=int, default=60)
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
        u, fig = solve(plant, prof, w, rec, noise, a.max_nfev)
        floors[w] = (fig, replay(plant, prof, u, w))
        print(f"{w}: solver {fig * 100:.2f} cm, replayed open loop through host.plant {floors[w][1] * 100:.2f} cm "
              f"({time.time() - t0:.0f} s)", flush=True)
    print()
    print("| window | oracle floor cm (replayed) | " + " | ".join(f"{k} known cm | ratio" for k in laws) + " |")
    print("|---|---|" + "---|---|" * len(laws))
    for w, (_, rep) in floors.items():
        print(f"| {w} | {rep * 100:.2f} | " + " | ".join(f"{laws[k][w] * 100:.2f} | {laws[k][w] / rep:.2f}"
                                                        for k in laws) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
