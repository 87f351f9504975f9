"""Plant: dead-zone, thruster lag, damping, surface and determinism."""
import math

import pytest

from host.plant import Plant, deadzone_thrust, load_plant


@pytest.fixture()
def params():
    return load_plant("paper_vehicle")


def test_zero_thrust_inside_deadzone(params):
    pl = Plant(params)
    for v in (-39.9, -20.0, 0.0, 6.99):
        for t in (0.0, 37.0, 100.0):
            assert pl.thrust(v, t) == 0.0
    assert pl.thrust(20.0, 0.0) > 0 and pl.thrust(-50.0, 0.0) < 0
    assert deadzone_thrust(10.0, -40, 7, 0.05, 0.06) == pytest.approx(0.18)


def test_lag_reaches_63_percent_at_one_time_constant(params):
    p = params.with_changes(vehicle={"net_buoyancy_n": 0.0}, environment={"disturbance_n": 0.0})
    pl = Plant(p, z0=1.0)
    n = int(round(p.tau / 0.01))
    for _ in range(n):
        pl.advance(30.0, 0.01)
    assert pl.v / 30.0 == pytest.approx(1 - math.exp(-1), abs=1e-4)


def test_terminal_velocity_matches_damping(params):
    p = params.with_changes(environment={"disturbance_n": 0.0}, thruster={"gain_variation": 0.0})
    pl = Plant(p, z0=1.0)
    u = 30.0
    for _ in range(600):
        pl.advance(u, 0.05)
    f = p.g_r * (u - p.u_r) - p.buoyancy
    dl, dq = p.d_lin, p.d_quad
    w_term = (-dl + math.sqrt(dl * dl + 4 * dq * f)) / (2 * dq)
    assert pl.w == pytest.approx(w_term, rel=1e-4)


def test_floats_at_surface(params):
    pl = Plant(params, z0=0.05)
    for _ in range(400):
        pl.advance(0.0, 0.05)
        assert pl.z >= 0.0
    assert pl.z == 0.0


def test_hover_inside_saturation_and_step_takes_seconds(params):
    assert params.u_r < params.hover_command_us() < params.u_cr
    p = params.with_changes(environment={"disturbance_n": 0.0}, thruster={"gain_variation": 0.0})
    pl = Plant(p, z0=0.5)
    pl.w = 0.0
    t = 0.0
    while pl.z < 0.65 and t < 60:
        pl.advance(p.u_cr, 0.05)
        t += 0.05
    assert 1.0 < t < 15.0


def test_same_seed_same_run_bit_for_bit(params):
    def run():
        pl = Plant(params, z0=0.5)
        out = []
        for k in range(300):
            pl.advance(15.0 + 10 * math.sin(k / 10), 0.05)
            out.append((pl.z, pl.measure()))
        return out

    assert run() == run()
    other = Plant(params.with_changes(environment={"seed": 2}), z0=0.5)
    other.advance(15.0, 0.05)
    assert [other.measure() for _ in range(50)] != [Plant(params, z0=0.5).measure() for _ in range(50)]


def test_sensor_quantised(params):
    pl = Plant(params, z0=0.5)
    for _ in range(100):
        z = pl.measure()
        assert abs(z / params.resolution - round(z / params.resolution)) < 1e-9


def test_bad_plant_file_refused(tmp_path):
    from codegen.profile import ProfileError

    bad = tmp_path / "p.toml"
    bad.write_text(open(load_plant.__globals__["PLANT_DIR"] / "paper_vehicle.toml").read().replace("mass_kg = 7.1", "mass_kg = -7.1"))
    with pytest.raises(ProfileError, match=r"\[vehicle\] mass_kg"):
        load_plant(bad)
