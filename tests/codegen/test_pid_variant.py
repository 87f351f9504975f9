"""The PID as a generated law (profile key controller = "pid", the law module codegen/laws/pid.py): struct,
lockstep, closed loops, firmware, telemetry."""
import difflib
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from codegen import contract
from codegen.law.design import FloatController
from codegen.law.emit import FixedTwin, struct_fields
from codegen.generate import render
from codegen.profile import ProfileError, load_profile, profile_from_dict
from codegen.variants import numerics_for, variant_for
from host.cbuild import CController
from host.controllers import make_controller
from host.firmware_sim import FirmwareSim, simulate_firmware
from host.metrics import last_max_abs_error
from host.plant import load_plant
from host.sim import simulate
from host.verify import verify

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
E1 = dict(z0=0.5, schedule=[(0.0, 0.65)], duration=85.0)


@pytest.fixture(scope="module")
def pid():
    return load_profile("pid")


def test_bundled_pid_profile_is_the_paper_profile_with_the_pid_law(pid):
    paper = load_profile("paper")
    assert (pid.name, pid.controller, paper.controller) == ("pid", "pid", "abc")
    # the same profile but for the law and the law's [tunable] gains
    same = {k: v for k, v in pid.raw.items() if k not in ("name", "controller", "tunable")}
    assert same == {k: v for k, v in paper.raw.items() if k not in ("name", "tunable")}
    assert set(pid.raw["tunable"]) == {"kp", "ki", "kd"}
    assert paper.with_changes(controller="pid").controller == "pid"
    assert type(variant_for(pid)).__name__ == "LawFixed" and variant_for(pid).law == "pid"


@pytest.mark.parametrize("bad", ["PID", "lqr", 1, True])
def test_bad_controller_value_is_refused_in_one_line_naming_the_key(bad):
    data = dict(load_profile("paper").raw, controller=bad)
    with pytest.raises(ProfileError, match=r"^[^\n]*: controller must be one of 'abc', 'pid', 'adrc' \(got") as e:
        profile_from_dict(data, src="x.toml")
    assert "\n" not in str(e.value)


def test_a_law_without_a_variant_in_that_numeric_format_is_refused(pid):
    assert "f32" not in numerics_for(pid)
    with pytest.raises(ProfileError, match=r"no generated variant for numeric = 'f32' of law 'pid'"):
        render(pid.with_changes(numeric="f32"))


def test_abc_outputs_unchanged_by_the_law_axis():
    """The paper profile (no controller key) renders exactly its goldens, and an explicit
    controller = "abc" renders the same C (only the profile hash in the preambles differs)."""
    paper = load_profile("paper")
    for numeric in ("fixed", "f32"):
        files = render(paper.with_changes(numeric=numeric))
        for name, text in files.items():
            want = (GOLDEN / "paper" / numeric / name).read_text()
            assert text == want, "".join(difflib.unified_diff(want.splitlines(True), text.splitlines(True)))
    explicit = paper.with_changes(controller="abc")
    a, b = render(paper), render(explicit)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].replace(paper.sha256, "H").replace("paper.toml (modified)", "") == \
            b[name].replace(explicit.sha256, "H").replace("paper.toml (modified)", "")


def test_state_types_come_from_the_law_module(pid):
    v = variant_for(pid)
    d = v.design(pid)
    names = [f.name for f in struct_fields(d)]
    assert list(v.twin(pid, d).State.__dataclass_fields__) == names
    fields = v.state_fields(pid, d)
    assert [f.name for f in fields] == names
    header = render(pid)["abc_controller.h"]
    assert [ln.split()[1].rstrip(";").split("[")[0] for ln in header.splitlines() if ln.startswith("    int32_t ")
            or ln.startswith("    uint32_t ")] == names
    assert "theta" not in names and {"integral", "aw_held"} <= set(names)
    assert set(contract.COMMON_STATE_FIELDS) <= set(names)


def test_pid_design_ranges_hold_the_gains_and_limits(pid):
    d = variant_for(pid).design(pid)
    g = pid.raw["pid"]
    lim = g["integral_limit_us"]
    box = {t.key: t for t in pid.tunable}
    decl = d.g.law.decls
    r = d.ranges
    # the integral's range is its clip; its next value stays inside; u_c0 holds the gains at the box's top
    assert r[decl["integral"].node.id] == (-lim, lim)
    e_max = max(abs(x) for x in r[decl["e"].node.id])
    assert max(abs(x) for x in r[decl["p_term"].node.id]) >= box["kp"].hi * e_max * 1e-6 * (1 - 1e-9)
    assert max(abs(x) for x in r[decl["u_c0"].node.id]) >= lim
    # the run-time gains at the profile's values are quantised to better than 1e-6 relative
    for G in d.gains.values():
        value = G.factor * g[{"kp": "kp_us_per_m", "ki": "ki_us_per_m_s", "kd": "kd_us_s_per_m"}[G.source]]
        assert abs(G.q_default * 2.0 ** -G.frac - value) <= 1e-6 * value
    assert {G.source for G in d.gains.values()} == {"kp", "ki", "kd"}


def test_lockstep_zero_lsb_and_no_saturation(pid):
    res = verify(pid, 4000, runs=4, seed=3)
    assert res.mismatch is None and res.max_lsb_diff == 0 and res.steps == 4000
    assert res.saturation_events == 0
    assert set(res.signals) == {f.name for f in struct_fields(variant_for(pid).design(pid))}
    assert any(n.startswith("adversarial") for n in res.run_names) and res.input_clamps > 0


def test_twin_follows_the_float_pid_step_by_step(pid):
    """The fixed twin and the float64 PID fed the same inputs: PWM within 1 µs (the integer rounding)."""
    t, f = FixedTwin(variant_for(pid).design(pid)), FloatController(pid, "pid")
    st, fs = t.init(), f.init()
    rng = np.random.default_rng(0)
    held = 0
    for k in range(2000):
        z = 0.5 + 0.2 * np.sin(k / 90.0) + 0.002 * rng.standard_normal()
        zd = 0.65 if (k // 400) % 2 == 0 else 0.3
        z = round(z * 1e6) / 1e6
        st = t.step(st, int(round(z * 1e6)), int(round(zd * 1e6)))
        fs, out = f.step(fs, z, zd)
        assert abs(st.pwm - out.pwm) <= 1.0, k
        assert abs(st.integral * 2.0 ** -t.F.fmt("integral") - fs["integral"]) < 1e-3
        held += st.aw_held
    assert held > 0 and st.sat_events == 0  # the anti-windup acted, the formats held


@pytest.fixture(scope="module")
def e1_float_and_c(pid):
    plant = load_plant()
    runs = {}
    for kind in ("pid", "c"):
        ctl = make_controller(kind, pid)
        runs[kind] = (ctl.name, simulate(pid, plant, ctl, E1["z0"], E1["schedule"], E1["duration"]))
    return runs


def test_generated_c_pid_tracks_e1_like_the_float_pid(e1_float_and_c):
    (nf, f), (nc, c) = e1_float_and_c["pid"], e1_float_and_c["c"]
    assert (nf, nc) == ("PID", "PID_c")
    ef, ec = last_max_abs_error(f), last_max_abs_error(c)
    assert ec <= 0.04 and abs(ec - ef) <= 0.005
    assert np.max(np.abs(c.z - f.z)) < 0.02  # the whole trajectory, not only its end
    assert np.all(c.pwm == np.round(c.pwm))  # the C commands whole µs


@pytest.fixture(scope="module")
def e1_firmware(pid):
    return simulate_firmware(pid, load_plant(), E1["z0"], E1["schedule"], E1["duration"])


def test_firmware_host_port_flies_e1_with_the_pid(pid, e1_firmware):
    run = e1_firmware
    assert last_max_abs_error(run) <= 0.04
    assert np.all(run.pwm >= 1500 + pid.u_cl) and np.all(run.pwm <= 1500 + pid.u_cr)
    assert run.fw.get("SAT_EVENTS") == 0 and run.fw.get("FAULTS") == 0
    # the PID reports no s or D_m-hat: the host port reads 0 for them; its states are its own
    assert np.all(run.s == 0) and np.all(run.s_eps == 0) and np.all(run.d_m == 0)
    from codegen.law.design import graph
    states = [d.name for d in graph(pid, "pid").states]
    assert run.fw.lib.host_law_n_states() == len(states)
    integral = run.fw.lib.host_law_state(states.index("integral"))
    assert integral != 0 and run.fw.lib.host_law_state(len(states)) == 0


def test_firmware_pwm_equals_the_c_pid_fed_the_same_depths(pid, e1_firmware):
    depth_um, pwm_us, _, setpoint_um = e1_firmware.fw_log
    assert len(depth_um) > 1000
    c = CController(pid)
    st = c.init()
    assert [int(c.step(st, z, sp).pwm) for z, sp in zip(depth_um, setpoint_um)] == pwm_us
    assert len(set(pwm_us)) > 10


def _frames(profile, t_end_us=8_000_000):
    fw = FirmwareSim(profile, load_plant(), z0=0.5)
    fw.lib.host_set_setpoint(650_000)
    buf, data = fw.ffi.new("uint8_t[]", 4096), b""
    for t in range(500_000, t_end_us + 1, 500_000):
        fw.run_until(t)
        n = fw.lib.host_uart_take(buf, 4096)
        data += bytes(fw.ffi.buffer(buf, n))
    mav = m2.MAVLink(None)
    mav.robust_parsing = True
    return fw, [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


@pytest.mark.parametrize("law", ["pid", "abc"])
def test_telemetry_frames_name_the_law(pid, law):
    prof = pid if law == "pid" else load_profile("paper")
    arr = contract.telemetry_for(law)
    fw, msgs = _frames(prof)
    states = [m for m in msgs if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert len(states) >= 7                  # 1 Hz telemetry (the radio budget) over 8 s
    assert all(s.name == arr.name and s.array_id == arr.array_id for s in states)
    servo = [m for m in msgs if m.get_type() == "SERVO_OUTPUT_RAW"][-1]   # every 2nd period (codegen/telemetry.py)
    same = next(s for s in states if s.time_usec == servo.time_usec)
    assert dict(zip(arr.fields, same.data))["pwm_us"] == servo.servo1_raw
    last = dict(zip(arr.fields, states[-1].data))
    assert last["mode"] == 1 and last["sat_events"] == 0
    # the frame's depth is the firmware's depth at the frame's time (1 Hz: the last frame may be
    # a second old, so not the plant's depth at the end of the run)
    fw.take_log()
    depth_um, _, time_us, _ = fw.log
    i = max(k for k, t in enumerate(time_us) if t <= states[-1].time_usec)
    assert abs(last["depth_m"] - depth_um[i] / 1e6) < 0.05
    if law == "pid":
        lim = prof.raw["pid"]["integral_limit_us"]
        assert abs(last["integral_us"]) <= lim and last["integral_us"] != 0
        assert abs(last["e_m"]) < 0.2 and abs(last["e_rate_m_s"]) < 1.0
        assert abs(last["u_c0_us"] - (last["u_us"] - (prof.u_r if last["u_c0_us"] >= 0 else prof.u_l))) < 1.0 \
            or last["u_us"] in (np.ceil(prof.u_cl), np.floor(prof.u_cr))


@pytest.mark.skipif(__import__("shutil").which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_firmware_cross_builds_with_the_pid(pid, tmp_path):
    """`make firmware PROFILE=pid`'s inner step: the ELF links, flies the PID and names its array."""
    import re
    import subprocess

    from codegen.generate import generate
    from codegen.telemetry import generate_mavlink

    root = Path(__file__).resolve().parents[2]
    generate(pid, tmp_path / "generated")
    mav = generate_mavlink(tmp_path / "mavlink")
    r = subprocess.run(["make", "-C", str(root / "firmware_stm32"), "firmware", f"BUILD={tmp_path}",
                        f"GEN={tmp_path / 'generated'}", f"MAVLINK={mav}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert not re.search(r"warning:", r.stdout + r.stderr, re.I)
    elf = (tmp_path / "abc-depth.elf").read_bytes()
    assert b"PIDSTATE" in elf and b"ABCSTATE" not in elf
    nm = subprocess.run(["arm-none-eabi-nm", str(tmp_path / "abc-depth.elf")], capture_output=True, text=True).stdout
    syms = {ln.split()[-1] for ln in nm.splitlines() if ln.strip()}
    assert {"abc_step", "abc_init", "app_step", "telem_poll"} <= syms and "abc_exp_table" not in syms
    assert not {s for s in syms if re.match(r"__aeabi_[fd](add|sub|mul|div)|malloc$", s)}
