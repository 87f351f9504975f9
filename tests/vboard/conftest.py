"""Shared fixtures of the virtual-board tests: the firmware image built once per session (default and broken)."""
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

try:
    import unicorn  # noqa: F401
    import elftools  # noqa: F401
    HAVE_UC = True
except ImportError:
    HAVE_UC = False

# deliberately broken images (each a real mistake one could make): board_config.h macros overridden,
# or (the baud, which the profile owns in the application build) an image built from another profile
BROKEN = {
    "pll": "-DBOARD_SYSCLK_HZ=168000000u",   # PLLN 336 instead of 360: SYSCLK 168 MHz
    "brr": {"telemetry": {"baud": 57600}},   # BRR for 57600 baud on the default profile's 9600 baud radio
    "psc": "-DBOARD_PWM_TICK_HZ=500000u",    # PSC 179: a 2 us tick, CCR 1500 = 3 ms
    "af": "-DBOARD_PWM_PORT=BOARD_PORT_A -DBOARD_PWM_PIN=6 -DBOARD_PWM_AF=1",  # PA6 in AF1 (TIM1_BKIN), not AF2 (TIM3_CH1): no pulses on the pin
}


def _skip_if_missing():
    if shutil.which("arm-none-eabi-gcc") is None or not HAVE_UC:
        pytest.skip("the virtual board needs arm-none-eabi-gcc and unicorn + pyelftools")


@pytest.fixture(scope="session")
def images(tmp_path_factory):
    """name -> ELF path: 'default' and each BROKEN variant, built in parallel from one generated controller."""
    _skip_if_missing()
    from codegen.generate import generate
    from codegen.profile import load_profile
    from codegen.telemetry import generate_mavlink

    base = tmp_path_factory.mktemp("vboard_fw")
    generate(load_profile(), base / "generated")
    mav = generate_mavlink(base / "mavlink")
    procs = {}
    for name, flags in [("default", "")] + list(BROKEN.items()):
        b = base / name
        gen = base / "generated"
        if isinstance(flags, dict):                     # another profile's settings
            gen = base / f"generated_{name}"
            generate(load_profile().with_changes(**flags), gen)
            flags = ""
        procs[name] = (b, subprocess.Popen(
            ["make", "-s", "-C", str(ROOT / "firmware_stm32"), "firmware", f"BUILD={b}", f"GEN={gen}",
             f"MAVLINK={mav}", f"EXTRA_CFLAGS={flags}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    out = {}
    for name, (b, p) in procs.items():
        log, _ = p.communicate()
        assert p.returncode == 0, f"{name} build failed:\n{log[-2000:]}"
        out[name] = b / "abc-depth.elf"
    return out


@pytest.fixture(scope="session")
def elf(images):
    return images["default"]
