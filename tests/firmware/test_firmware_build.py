"""`make firmware`'s inner step: the application ELF (board + app + driver + generated controller)."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from codegen.generate import generate
from codegen.profile import load_profile

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                                reason="arm-none-eabi-gcc not installed (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)")


@pytest.fixture(scope="module", params=["fixed", "f32"])
def built(request, tmp_path_factory):
    """The firmware with the fixed-point controller, and with the float32 one (numeric = "f32")."""
    from codegen.telemetry import generate_mavlink

    b = tmp_path_factory.mktemp("fw")
    generate(load_profile().with_changes(numeric=request.param), b / "generated")
    mav = generate_mavlink(b / "mavlink")
    r = subprocess.run(["make", "-C", str(ROOT / "firmware_stm32"), "firmware", f"BUILD={b}", f"GEN={b / 'generated'}",
                        f"MAVLINK={mav}"], capture_output=True, text=True)
    return b, r


def test_links_without_warnings_and_prints_size(built):
    b, r = built
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert not re.search(r"warning:", r.stdout + r.stderr, re.I)
    assert re.search(r"text\s+data\s+bss", r.stdout)
    for ext in ("elf", "bin", "hex", "map"):
        assert (b / f"abc-depth.{ext}").stat().st_size > 0


def test_elf_holds_the_application_and_no_float_helpers(built):
    b, _ = built
    nm = subprocess.run(["arm-none-eabi-nm", str(b / "abc-depth.elf")], capture_output=True, text=True).stdout
    syms = {ln.split()[-1] for ln in nm.splitlines() if ln.strip()}
    assert {"main", "app_step", "abc_step", "ms5837_poll", "Reset_Handler", "abc_hal_pwm_write_us", "telem_poll"} <= syms
    assert not {s for s in syms if re.match(r"__aeabi_[fd](add|sub|mul|div)|malloc$", s)}


def test_rate_refused_by_the_build(built, tmp_path):
    """A forged abc_app_config.h whose period the OSR cannot meet stops the cross-compile."""
    b, _ = built
    gen = tmp_path / "gen"
    shutil.copytree(b / "generated", gen)
    cfg = gen / "abc_app_config.h"
    cfg.write_text(cfg.read_text().replace("#define APP_PERIOD_US 50000u", "#define APP_PERIOD_US 10000u"))
    r = subprocess.run(["make", "-C", str(ROOT / "firmware_stm32"), "firmware", f"BUILD={tmp_path / 'b'}", f"GEN={gen}",
                        f"MAVLINK={b / 'mavlink'}"], capture_output=True, text=True)
    assert r.returncode != 0 and "app_rate_fits_osr" in (r.stdout + r.stderr)
