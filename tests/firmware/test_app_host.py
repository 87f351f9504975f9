"""The whole firmware application on the host: arming, failsafe on every sensor fault, clean resume,
PWM equal to the generated controller's, E1 claims, the port's PWM clamp, the rate check."""
import subprocess

import numpy as np
import pytest

from codegen.generate import render
from codegen.profile import ProfileError, load_profile
from host.cbuild import CController
from host.firmware_sim import FirmwareSim, simulate_firmware
from host.metrics import in_deadzone_count, last_max_abs_error, window_metrics
from host.plant import load_plant
from codegen.laws.abc_profile import settings as S

MODE_ARMING, MODE_CONTROL, MODE_FAULT = 0, 1, 2
PERIOD_US = 50_000


@pytest.fixture()
def fw():
    p = load_profile()
    f = FirmwareSim(p, load_plant(), z0=0.5)
    f.lib.host_set_setpoint(500_000)
    return f


def test_neutral_until_armed_then_control(fw):
    arm_us = int(load_profile().firmware["arming_s"] * 1e6)
    pwms = []
    fw.run_until(arm_us - 1000, on_pass=lambda f: pwms.append(f.get("PWM")))
    assert set(pwms) == {1500} and fw.get("MODE") == MODE_ARMING
    fw.run_until(arm_us + 2 * PERIOD_US)
    assert fw.get("MODE") == MODE_CONTROL and fw.get("CONTROL_STEPS") >= 1
    assert fw.get("WDT_REFRESHES") == fw.get("PASSES")  # the superloop refreshes once per pass
    # the chip model (host/ms5837_model.py) saw the driver keep every datasheet rule
    assert fw.sensor.violations == [] and fw.sensor.early_reads == 0 and fw.sensor.resets == 1


def test_bad_prom_crc_never_starts_control_until_fixed(fw):
    fw.sensor.faults.bad_crc = True
    fw.run_until(4_000_000)
    assert fw.get("MODE") == MODE_ARMING and fw.get("PWM") == 1500 and fw.get("CONTROL_STEPS") == 0
    assert fw.get("FAULT_FLAGS") & 0x2 and fw.get("SENSOR_LAST_ERROR") == -4
    fw.sensor.faults.bad_crc = False
    fw.run_until(4_200_000)
    assert fw.get("MODE") == MODE_CONTROL


FAULTS = [("nack_write", -1, 0x1), ("nack_read", -1, 0x1), ("timeout", -2, 0x1), ("zero_reading", -5, 0x4),
          ("ones_reading", -6, 0x4), ("stuck", -7, 0x4)]


@pytest.mark.parametrize("name,code,flag", FAULTS)
def test_each_sensor_fault_fails_safe_and_resumes_cleanly(fw, name, code, flag):
    states_at_start = [fw.lib.host_law_state(k) for k in range(fw.lib.host_law_n_states())]
    fw.run_until(13_000_000)  # arming + 10 s of control at 0.5 m
    assert fw.get("MODE") == MODE_CONTROL
    states = lambda f: [f.lib.host_law_state(k) for k in range(f.lib.host_law_n_states())]  # noqa: E731
    theta_before = states(fw)
    assert len(theta_before) > 9 and theta_before != states_at_start  # the law adapted: the check below can fail
    pwm_before = fw.get("PWM")
    resets_before = fw.get("SENSOR_RESETS")
    t_fault = fw.t_us
    setattr(fw.sensor.faults, name, True if name == "stuck" else -1)
    seen = {}

    def watch(f):
        if f.get("PWM") == 1500 and "neutral_at" not in seen and f.get("MODE") == MODE_FAULT:
            seen["neutral_at"] = f.t_us
            seen["theta"] = states(f)

    fw.run_until(t_fault + (60 if name == "stuck" else 1) * PERIOD_US * 2, on_pass=watch)
    assert fw.get("MODE") == MODE_FAULT and fw.get("PWM") == 1500
    assert fw.get("FAULT_FLAGS") & flag and fw.get("SENSOR_LAST_ERROR") == code
    assert fw.get("SENSOR_RESETS") > resets_before  # recovery by reset, as the datasheet says
    if name != "stuck":
        assert seen["neutral_at"] - t_fault <= PERIOD_US  # neutral within one control period
    # adaptation frozen while faulted (a stuck sensor is only recognised after 50 identical readings,
    # so for it the estimates may have moved before the fault was declared)
    assert states(fw) == seen["theta"]
    if name != "stuck":
        assert seen["theta"] == theta_before
    setattr(fw.sensor.faults, name, False if name == "stuck" else 0)
    steps = fw.get("CONTROL_STEPS")
    fw.run_until(fw.t_us + 20 * PERIOD_US)
    assert fw.get("MODE") == MODE_CONTROL and fw.get("CONTROL_STEPS") > steps
    # clean resume: filters restarted at the measurement, adaptive estimates as before the fault
    assert abs(fw.get("PWM") - pwm_before) <= 2 * S(load_profile()).omega2 + 4
    fw.run_until(fw.t_us + 800 * PERIOD_US)  # back at the set-point after the drift while neutral
    assert abs(fw.plant.z - 0.5) < 0.04
    assert fw.sensor.violations == [] and fw.sensor.early_reads == 0   # recovery kept the datasheet's rules


def test_port_clamps_pwm_whatever_the_caller_asks(fw):
    assert fw.lib.abc_hal_pwm_write_us(2000) == 1532
    assert fw.lib.abc_hal_pwm_write_us(1000) == 1435
    assert fw.lib.abc_hal_pwm_write_us(1500) == 1500
    assert fw.lib.abc_hal_pwm_write_us(0) == 1435 and fw.lib.abc_hal_pwm_write_us(65535) == 1532


@pytest.fixture(scope="module")
def e1_runs():
    p, pl = load_profile(), load_plant()
    wic = simulate_firmware(p, pl, 0.5, [(0.0, 0.65)], 85.0, warmup=120.0)
    log = wic.fw_log
    woc = simulate_firmware(p.with_changes(thruster={"deadzone_compensation": False}), pl, 0.5, [(0.0, 0.65)], 85.0,
                            warmup=120.0)
    return p, wic, woc, log


def test_e1_with_the_firmware_meets_the_claims(e1_runs):
    p, wic, woc, _ = e1_runs
    a, b = window_metrics(wic, 0, 85, 0.5), window_metrics(woc, 0, 85, 0.5)
    assert a["rmse_m"] < b["rmse_m"] and a["ia_m"] < b["ia_m"]
    assert last_max_abs_error(wic) <= 0.04
    assert np.all(wic.pwm >= 1500 + p.u_cl) and np.all(wic.pwm <= 1500 + p.u_cr)
    assert in_deadzone_count(wic, p.u_l, p.u_r) == 0
    assert wic.fw.get("SAT_EVENTS") == 0 and wic.fw.get("FAULTS") == 0


def test_firmware_pwm_equals_c_controller_fed_the_same_depths(e1_runs):
    """From boot (arming, warm-up, E1): every control step's PWM equals the C controller's on the same samples."""
    p, _, _, (depth_um, pwm_us, _, setpoint_um) = e1_runs
    assert len(depth_um) > 4000
    c = CController(p)
    st = c.init()
    out = [int(c.step(st, z, sp).pwm) for z, sp in zip(depth_um, setpoint_um)]
    assert out == pwm_us
    assert len(set(pwm_us)) > 10  # the sequence is not trivial


def test_rate_the_osr_cannot_sustain_is_refused(tmp_path):
    p = load_profile()
    with pytest.raises(ProfileError, match=r"rate_hz.*osr"):
        p.with_changes(loop={"rate_hz": 100.0})
    # and the generated header's own compile-time check
    text = render(p)["abc_app_config.h"].replace("#define APP_PERIOD_US 50000u", "#define APP_PERIOD_US 10000u")
    (tmp_path / "abc_app_config.h").write_text(text)
    (tmp_path / "t.c").write_text('#include "abc_app_config.h"\nint main(void) { return 0; }\n')
    r = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-c", "t.c"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0 and "app_rate_fits_osr" in r.stderr
