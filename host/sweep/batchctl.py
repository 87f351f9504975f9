"""Controllers stepped over a lane axis: the float references vectorised in numpy, the generated C
through its ``abc_step_states`` API, anything else one lane at a time.

`batch_controller(ctl, n)` takes the object `host.controllers.make_controller` built and
returns a batch with ``step(z_meas, z_d) -> u`` (arrays over the n lanes, u in µs around
neutral, as the plant takes it) and ``neutral`` (µs).  The dispatch is on the object's type,
not its name.  A law module's batch is generated from its trace (codegen/law/floatgen.py), so a
lane equals the scalar controller up to the last bit of numpy's exp (the ABC's memberships); the
cascade's numpy version repeats the scalar code of `codegen.reference` operation for operation.
"""
from __future__ import annotations

import numpy as np

from codegen.law.design import FloatController
from codegen.reference import ArduSubCascade, estimator_gains, lowpass_alpha


def _clamp(x, lo, hi):
    return np.where(x < lo, lo, np.where(x > hi, hi, x))


class _EstRef:
    """Estimator and reference shaping of codegen.reference on arrays (the cascade's)."""

    def __init__(self, profile, n):
        self.p = profile
        self.g = estimator_gains(profile.estimator_bandwidth_hz, profile.dt)
        self.started = False
        self.z = self.v = self.a = np.zeros(n)
        self.r = self.r1 = self.r2 = np.zeros(n)

    def update(self, z_meas, z_d):
        p, dt = self.p, self.p.dt
        if not self.started:
            self.started = True
            self.z, self.v, self.a = z_meas.copy(), np.zeros_like(z_meas), np.zeros_like(z_meas)
            self.r = z_meas.copy() if p.reference_shaping == "filter" else np.array(z_d, dtype=float)
            self.r1, self.r2 = np.zeros_like(z_meas), np.zeros_like(z_meas)
        else:
            g, h, k = self.g
            zp = self.z + dt * self.v + 0.5 * dt * dt * self.a
            vp = self.v + dt * self.a
            r = z_meas - zp
            self.z, self.v, self.a = zp + g * r, vp + (h / dt) * r, self.a + (2.0 * k / (dt * dt)) * r
        if p.reference_shaping == "step":
            self.r, self.r1, self.r2 = np.array(z_d, dtype=float), np.zeros_like(z_meas), np.zeros_like(z_meas)
        else:
            wn = p.reference_wn
            r2 = wn * wn * (z_d - self.r) - 2.0 * wn * self.r1
            r1 = self.r1 + dt * r2
            self.r, self.r1, self.r2 = self.r + dt * r1, r1, r2


class BatchLaw:
    """A law module's float64 reference (codegen/law FloatController) on arrays: the batched step
    generated from the same trace (codegen/law/floatgen.py BatchLaw), so a lane equals the scalar run."""

    def __init__(self, ctl, n: int):
        from codegen.law.floatgen import BatchLaw as _B

        self.law = _B(ctl.g, n)
        self.law.tun = {k: np.full(n, v) for k, v in ctl.law.tun.items()}
        self.st = self.law.init()
        self.neutral = ctl.p.neutral_us

    def step(self, z_meas, z_d):
        self.st, sig = self.law.step(self.st, {"zm": np.asarray(z_meas) * 1e6, "zd": np.asarray(z_d, dtype=float) * 1e6})
        return sig["u"]


class BatchCascade:
    """codegen.reference.ArduSubCascade on arrays (tuned or stock gains, as the object holds)."""

    def __init__(self, ctl: ArduSubCascade, n: int):
        self.p, self.g = ctl.p, dict(ctl.g)
        self.neutral = ctl.p.neutral_us
        self.er = _EstRef(ctl.p, n)
        self.a_f, self.integ, self.thr_f = np.zeros(n), np.zeros(n), np.zeros(n)
        self.al1 = lowpass_alpha(self.g["acc_filter_hz"], ctl.p.dt)
        self.al2 = lowpass_alpha(self.g["throttle_filter_hz"], ctl.p.dt)

    def step(self, z_meas, z_d):
        p, g, er = self.p, self.g, self.er
        er.update(z_meas, z_d)
        vmax = g["speed_max_m_s"] * 100.0
        vel_t = er.r1 * 100.0 + _clamp(g["pos_p"] * (er.r - er.z) * 100.0, -vmax, vmax)
        acc_t = er.r2 * 100.0 + g["vel_p"] * (vel_t - er.v * 100.0)
        err = acc_t - er.a * 100.0
        a_f = self.a_f + self.al1 * (err - self.a_f)
        d_term = g["acc_d"] * (a_f - self.a_f) / p.dt
        pid = g["acc_p"] * a_f + self.integ + d_term
        thr_raw = pid * 0.001
        thr_f = self.thr_f + self.al2 * (thr_raw - self.thr_f)
        thr = _clamp(thr_f, -1.0, 1.0)
        u_c0 = thr * g["pwm_span_us"]
        x = p.ext
        if x["feedforward"]:
            u_c0 = u_c0 + (x["ff_mass_kg"] * er.r2 + x["ff_damping_n_s_per_m"] * er.r1) / x["ff_gain_n_per_us"]
        u = _clamp(u_c0, p.u_cl, p.u_cr)
        at_top, at_bottom = u >= p.u_cr, u <= p.u_cl
        hold = (at_top & (a_f > 0)) | (at_bottom & (a_f < 0))
        upd = _clamp(self.integ + g["acc_i"] * a_f * p.dt, -g["acc_imax"], g["acc_imax"])
        self.integ = np.where(hold, self.integ, upd)
        self.a_f, self.thr_f = a_f, thr_f
        return u


class BatchC:
    """The generated C (fixed or f32) over n separate states: one abc_step_states call per period."""

    def __init__(self, adapter, n: int):
        core = adapter.impl
        self.ffi, self.lib = core.ffi, core.lib
        self.neutral = float(round(core.variant_profile.neutral_us))   # ABC_PWM_NEUTRAL of every variant
        self.n = n
        self.st = self.ffi.new("abc_state_t[]", n)
        for i in range(n):
            self.lib.abc_init(self.st + i)
        self.pwm = np.zeros(n, dtype=np.int32)
        self._pp = self.ffi.cast("int32_t *", self.ffi.from_buffer(self.pwm))

    def step(self, z_meas, z_d):
        zu = np.ascontiguousarray(np.rint(z_meas * 1e6).astype(np.int32))  # int(round(z * 1e6)), half to even
        du = np.ascontiguousarray(np.rint(np.broadcast_to(z_d, z_meas.shape) * 1e6).astype(np.int32))
        f = self.ffi
        self.lib.abc_step_states(self.st, f.cast("int32_t *", f.from_buffer(zu)), f.cast("int32_t *", f.from_buffer(du)),
                                 self._pp, self.n)
        return self.pwm.astype(np.float64) - self.neutral


class BatchScalar:
    """Any other controller (e.g. the Python fixed-point twin): one scalar step per lane."""

    def __init__(self, ctl, n: int):
        self.ctl = ctl
        self.st = [ctl.init() for _ in range(n)]
        prof = getattr(ctl, "p", None)
        self.neutral = None if prof is None else prof.neutral_us

    def step(self, z_meas, z_d):
        zd = np.broadcast_to(z_d, z_meas.shape)
        u = np.empty(len(z_meas))
        for i in range(len(z_meas)):
            self.st[i], out = self.ctl.step(self.st[i], float(z_meas[i]), float(zd[i]))
            u[i] = out.u
            if self.neutral is None:
                self.neutral = out.pwm - out.u
        return u


def batch_controller(ctl, n: int):
    """The batch form of controller object `ctl` for n lanes (type dispatch; see the module doc)."""
    if isinstance(ctl, FloatController):
        return BatchLaw(ctl, n)
    if isinstance(ctl, ArduSubCascade):
        return BatchCascade(ctl, n)
    from host.cbuild import CController

    if isinstance(getattr(ctl, "impl", None), CController):
        return BatchC(ctl, n)
    return BatchScalar(ctl, n)
