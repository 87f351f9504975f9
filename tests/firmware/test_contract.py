"""The contract (codegen/contract.py): a profile's neutral and baud reach boot, failsafe, the app,
the UART and the cross-compiled ELF, from their one home; a profile change rebuilds what it reaches."""
import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from codegen import contract
from codegen.generate import generate, render
from codegen.profile import load_profile
from codegen.resources import firmware_dir
from host.firmware_sim import FirmwareSim
from host.plant import load_plant

NEUTRAL, BAUD = 1490, 57600


def odd_profile(**extra):
    return load_profile().with_changes(thruster={"neutral_us": float(NEUTRAL)}, telemetry={"baud": BAUD}, **extra)


def test_state_fields_of_both_twins_and_the_c_struct_come_from_the_law():
    """The C struct's fields, their order and C types, are the twin's (both from the law's trace), and
    every law's struct holds the fields the application reads (contract.COMMON_STATE_FIELDS)."""
    from codegen.variants import variant_for

    for numeric in ("fixed", "f32"):
        p = load_profile().with_changes(numeric=numeric)
        v = variant_for(p)
        h = render(p)["abc_controller.h"]
        body = h[h.index("typedef struct abc_state"):h.index("} abc_state_t;")]
        got = re.findall(r"^\s+(\w+)\s+(\w+)(?:\[\d+\])?;", body, re.M)
        twin = list(v.twin(p).init().as_dict())
        assert [n for _, n in got] == twin
        assert set(contract.COMMON_STATE_FIELDS) <= set(twin)
        assert {t for t, _ in got} == ({"int32_t", "uint32_t", "float"} if numeric == "f32" else {"int32_t", "uint32_t"})


def test_settings_header_carries_every_setting_and_the_abcstate_layout():
    text = render(odd_profile())["abc_app_config.h"]
    for s, v in contract.settings_values(odd_profile()):
        assert re.search(rf"^#define {s.name} {re.escape(s.literal(v))}  ", text, re.M), s.name
    for i, name in enumerate(contract.ABCSTATE):
        assert f"#define ABCSTATE_{name.upper()} {i}\n" in text


@pytest.mark.parametrize("change, match", [
    (dict(firmware={"arming_s": 10000.0}), r"\[firmware\] arming_s gives APP_ARMING_US = 10000000000, which does not "
                                           r"fit the firmware's uint32_t"),
    (dict(firmware={"sample_timeout_periods": 100_000_000}), r"sample_timeout_periods gives APP_SAMPLE_TIMEOUT_US"),
    (dict(sensor={"fluid_density_kg_m3": 65536}), r"fluid_density_kg_m3 = 65536 is outside the physical range"),
    (dict(name='x*/y'), r"name 'x\*/y' must be"),
])
def test_a_value_beyond_its_c_type_or_physics_is_refused_at_load_naming_the_key(change, match):
    from codegen.profile import ProfileError

    with pytest.raises(ProfileError, match=match):
        load_profile().with_changes(**change)


def test_render_refuses_a_setting_beyond_its_c_type_even_past_validation():
    """The renderer checks again (a second line of defence behind the validator)."""
    from dataclasses import replace

    from codegen.profile import ProfileError

    p = load_profile()
    bad = replace(p, firmware=dict(p.firmware, arming_s=10000.0))
    with pytest.raises(ProfileError, match="APP_ARMING_US = 10000000000 does not fit uint32_t"):
        render(bad)


def test_ms5837_timing_is_read_from_the_driver_header():
    conv, margin = contract.ms5837_timing()
    text = (firmware_dir() / "app" / "ms5837.h").read_text()
    assert f"#define MS5837_CONV_US_OSR4096 {conv[4096]}u" in text and f"MS5837_CONV_MARGIN_US  {margin}u" in text
    assert contract.sensor_cycle_us(4096) == 2 * (conv[4096] + margin)


def test_host_port_uses_the_profile_neutral_at_boot_in_failsafe_and_the_baud():
    p = odd_profile()
    fw = FirmwareSim(p, load_plant(), z0=0.5)
    fw.lib.host_set_setpoint(500_000)
    assert fw.get("UART_BAUD") == BAUD
    arm_us = int(p.firmware["arming_s"] * 1e6)
    boot = []
    fw.run_until(arm_us - 1000, on_pass=lambda f: boot.append(f.get("PWM")))
    assert set(boot) == {NEUTRAL}                                # boot and arming: the profile's neutral
    fw.run_until(arm_us + 40 * 50_000)
    assert fw.get("MODE") == 1
    ctl_pwm = fw.get("PWM")
    fw.sensor.faults.nack_read = -1                              # sustained sensor fault -> failsafe
    fw.run_until(fw.t_us + 4 * 50_000)
    assert fw.get("MODE") == 2 and fw.get("PWM") == NEUTRAL
    # the controller's own neutral is the same number, and its output stays in the band around it
    from host.cbuild import CController

    c = CController(p)
    assert c.init().pwm == NEUTRAL                               # the controller's state at init: neutral
    assert NEUTRAL - 65 <= ctl_pwm <= NEUTRAL + 32


needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                               reason="arm-none-eabi-gcc not installed (apt-get install gcc-arm-none-eabi "
                                      "libnewlib-arm-none-eabi)")


def make_firmware(b: Path, profile) -> subprocess.CompletedProcess:
    from codegen.telemetry import generate_mavlink

    generate(profile, b / "generated")
    mav = generate_mavlink(b / "mavlink")
    return subprocess.run(["make", "-C", str(firmware_dir()), "firmware", f"BUILD={b}", f"GEN={b / 'generated'}",
                           f"MAVLINK={mav}"], capture_output=True, text=True)


def build_settings(elf: Path) -> dict:
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as f:
        e = ELFFile(f)
        sym = e.get_section_by_name(".symtab").get_symbol_by_name("abc_build_settings")[0]
        addr, size = sym["st_value"], sym["st_size"]
        for seg in e.iter_segments():
            if seg["p_type"] == "PT_LOAD" and seg["p_vaddr"] <= addr < seg["p_vaddr"] + seg["p_filesz"]:
                raw = seg.data()[addr - seg["p_vaddr"]:addr - seg["p_vaddr"] + size]
                break
    vals = [int.from_bytes(raw[i:i + 4], "little") for i in range(0, size, 4)]
    return dict(zip(("layout", "neutral", "min", "max", "frame_hz", "baud"), vals))


@needs_arm
def test_elf_carries_the_profile_settings_and_a_profile_change_rebuilds_what_it_reaches(tmp_path):
    pytest.importorskip("elftools")
    r = make_firmware(tmp_path, odd_profile())
    assert r.returncode == 0, r.stderr[-2000:]
    assert build_settings(tmp_path / "abc-depth.elf") == {"layout": contract.SETTINGS_LAYOUT, "neutral": NEUTRAL,
                                                          "min": NEUTRAL - 65, "max": NEUTRAL + 32,
                                                          "frame_hz": 50, "baud": BAUD}
    # the board review's stale build: frame rate and band changed, the same BUILD, make again
    changed = odd_profile(firmware={"pwm_frame_hz": 400})
    changed = changed.with_changes(thruster={"saturation_us": [-66.0, 35.0]})
    cfg = tmp_path / "generated" / "abc_app_config.h"
    r = make_firmware(tmp_path, changed)
    assert r.returncode == 0, r.stderr[-2000:]
    got = build_settings(tmp_path / "abc-depth.elf")
    assert (got["frame_hz"], got["min"], got["max"]) == (400, NEUTRAL - 66, NEUTRAL + 35)
    # every object whose dependencies name the settings header was rebuilt after it changed
    reached = []
    for d in (tmp_path / "fw").rglob("*.d"):
        if "abc_app_config.h" in d.read_text():
            obj = d.with_suffix(".o")
            reached.append(obj.name)
            assert obj.stat().st_mtime_ns >= cfg.stat().st_mtime_ns, obj
    assert {"pwm.o", "uart.o", "hal_stm32.o", "app.o", "telemetry.o"} <= set(reached)
    # and the registers say so: booted on the virtual board, TIM3 runs a 2,500 µs frame (ARR 2499)
    if importlib.util.find_spec("unicorn") is not None:
        from host.vboard.board import VirtualBoard

        b = VirtualBoard(tmp_path / "abc-depth.elf")
        fig = b.check()
        assert abs(fig["pwm_period_us"] - 2500.0) < 1e-6 and fig["pwm_pulse_us_at_boot"] == NEUTRAL


@needs_arm
def test_board_code_refuses_a_settings_override_and_another_layout(tmp_path):
    cc = "arm-none-eabi-gcc"
    gen = tmp_path / "gen"
    generate(load_profile(), gen)
    src = tmp_path / "t.c"
    src.write_text('#include "board_config.h"\nint t_dummy;\n')
    base = [cc, "-fsyntax-only", "-DABC_APP_SETTINGS", "-I", str(gen), "-I", str(firmware_dir() / "board"), str(src)]
    assert subprocess.run(base, capture_output=True).returncode == 0
    r = subprocess.run(base + ["-DBOARD_UART_BAUD=115200u"], capture_output=True, text=True)
    assert r.returncode != 0 and "come from the profile" in r.stderr
    cfg = gen / "abc_app_config.h"
    cfg.write_text(cfg.read_text().replace(f"APP_SETTINGS_LAYOUT {contract.SETTINGS_LAYOUT}", "APP_SETTINGS_LAYOUT 1"))
    r = subprocess.run(base, capture_output=True, text=True)
    assert r.returncode != 0 and "another settings layout" in r.stderr


def test_the_pil_builds_with_the_flags_the_firmware_makefile_sets():
    """The Makefile is the flags' one home; the PIL reads ARCH and CFLAGS from it."""
    import re as _re

    from host.pil import build as pil_build

    mk = (firmware_dir() / "Makefile").read_text()
    arch = _re.search(r"^ARCH\s*:=\s*(.*)$", mk, _re.M).group(1).split()
    assert pil_build.ARCH == arch and pil_build.CFLAGS[:len(arch)] == arch
    assert "-ffp-contract=off" in pil_build.CFLAGS and "-Os" in pil_build.CFLAGS
    assert not {"-MMD", "-MP"} & set(pil_build.CFLAGS)
