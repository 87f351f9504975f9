"""Property: every profile the validator accepts generates C that compiles with -Werror, builds the
host port, and cross-compiles (arm-none-eabi-gcc); a refused one is refused with one ProfileError.

Hypothesis draws profiles across (and beyond) the accepted space: loop rate and OSR, neutral and
band, dead-zone, gains, bounds, depth range, density and surface pressure, arming and timeout,
telemetry rate, baud and system id, numeric variant.
"""
import shutil
import subprocess

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from codegen.generate import generate  # noqa: E402
from codegen.profile import ProfileError, load_profile, profile_from_dict  # noqa: E402
from codegen.resources import firmware_dir  # noqa: E402

BASE = load_profile().raw
ARM = shutil.which("arm-none-eabi-gcc") is not None


@st.composite
def profiles(draw):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    d["name"] = draw(st.from_regex(r"[A-Za-z][A-Za-z0-9_.-]{0,12}", fullmatch=True))
    d["numeric"] = draw(st.sampled_from(["fixed", "f32"]))
    d["loop"] = {"rate_hz": draw(st.sampled_from([5.0, 10.0, 20.0, 25.0, 40.0, 50.0]))}
    d["sensor"]["osr"] = draw(st.sampled_from([256, 512, 1024, 2048, 4096]))
    neutral = draw(st.integers(1000, 2000))
    u_l, u_r = -draw(st.floats(5, 60)), draw(st.floats(2, 30))
    u_cl, u_cr = u_l - draw(st.floats(10, 60)), u_r + draw(st.floats(10, 60))
    d["thruster"] = dict(d["thruster"], neutral_us=float(neutral), deadzone_us=[u_l, u_r], saturation_us=[u_cl, u_cr])
    lim = min(u_cr - u_r, u_l - u_cl)
    om1 = draw(st.floats(0.2, 0.9)) * lim
    d["bounds"] = {"omega1": om1, "omega2": draw(st.floats(0.01, 0.99)) * (lim - om1)}
    scale = {k: draw(st.floats(0.25, 4.0)) for k in BASE["gains"]}
    d["gains"] = {k: v * scale[k] for k, v in BASE["gains"].items()}
    # the [tunable] boxes around the drawn gains: the paper's relative box, its width drawn too
    w = draw(st.floats(1.0, 3.0))
    d["tunable"] = {k: [d["gains"][k] / w, d["gains"][k] * w] for k in BASE["tunable"]}
    hi = draw(st.floats(1.0, 300.0))
    d["sensor"].update(depth_range_m=[0.0, hi], fluid_density_kg_m3=draw(st.integers(900, 1300)),
                       surface_pressure_pa=draw(st.integers(30_000, 120_000)))
    d["firmware"] = dict(d["firmware"], arming_s=draw(st.floats(0.0, 4000.0)),
                         sample_timeout_periods=draw(st.integers(1, 50_000)),
                         setpoint_range_m=[0.0, hi * draw(st.floats(0.1, 1.0))],
                         pwm_frame_hz=draw(st.sampled_from([50, 400])))
    d["telemetry"] = dict(d["telemetry"], rate_hz=draw(st.sampled_from([0.5, 1.0, 2.0, 4.0])),
                          baud=draw(st.sampled_from([9600, 19200, 57600, 115200])),
                          system_id=draw(st.integers(1, 255)))
    return d


def cross_compile(gen, tmp):
    """The whole application, compiled for the Cortex-M4F (objects; the link is tested elsewhere)."""
    from codegen.telemetry import generate_mavlink

    fw = firmware_dir()
    mav = generate_mavlink(tmp.parent / "mavlink_shared")
    from codegen.contract import firmware_flags

    flags = firmware_flags()["cflags"] + ["-DABC_APP_SETTINGS", "-I", str(gen), "-I", str(fw / "board"),
                                          "-I", str(fw / "hal"), "-I", str(fw / "app"), "-isystem", str(mav)]
    srcs = [gen / "abc_controller.c"] + [fw / "app" / n for n in ("app.c", "calib.c", "telemetry.c", "ms5837.c")] + \
           [fw / "board" / n for n in ("hal_stm32.c", "pwm.c", "uart.c")]
    for s in srcs:
        r = subprocess.run(["arm-none-eabi-gcc", *flags, "-c", str(s), "-o", str(tmp / (s.stem + ".o"))],
                           capture_output=True, text=True)
        assert r.returncode == 0, f"{s.name}: {r.stderr[-2000:]}"


# 6 examples by default (each builds three times: 6 % of the profile's count, at least 1); no shrinking
# (a failure is reported as drawn)
@settings(max_examples=max(1, 6 * settings.default.max_examples // 100), deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                                 HealthCheck.function_scoped_fixture])
@given(data=profiles())
def test_every_accepted_profile_builds_host_and_target(data, tmp_path_factory):
    try:
        prof = profile_from_dict(data, src="drawn")
    except ProfileError as exc:
        assert "\n" not in str(exc)            # refused: one line naming the key
        hypothesis.assume(False)
    tmp = tmp_path_factory.mktemp("prop")
    try:
        generate(prof, tmp / "gen")
    except ProfileError as exc:                  # the design may refuse (formats cannot hold): one line
        assert "\n" not in str(exc)
        assert not (tmp / "gen").exists()
        hypothesis.assume(False)
    r = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wconversion", "-Wshadow", "-Werror", "-c",
                        str(tmp / "gen" / "abc_controller.c"), "-o", str(tmp / "c.o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    from host.firmware_sim import build as build_host_port

    mod = build_host_port(prof)
    assert mod.lib.host_get(mod.lib.HOST_UART_BAUD) == prof.telemetry["baud"]
    if ARM:
        cross_compile(tmp / "gen", tmp)
