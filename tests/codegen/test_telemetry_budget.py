"""The link budget works without pymavlink: its frame sizes are data (codegen/telemetry.py),
checked here against pymavlink's own packing, and rendering the controller's C needs no
pymavlink at all (only building the MAVLink C library does)."""
import subprocess
import sys
from pathlib import Path

import pytest

from codegen.telemetry import MAVLINK2_OVERHEAD, PAYLOAD_BYTES, frame_sizes

ROOT = Path(__file__).resolve().parents[2]

NO_PYMAVLINK = r"""
import sys
sys.modules["pymavlink"] = None          # any import of pymavlink (or a submodule) raises ImportError
from codegen.generate import render
from codegen.profile import load_profile
from codegen.telemetry import check_budget

p = load_profile()
for prof in (p, p.with_changes(numeric="f32")):
    files = render(prof)
    assert "abc_controller.c" in files, sorted(files)
check_budget(p)
assert not any(m == "pymavlink" or m.startswith("pymavlink.") for m in sys.modules if sys.modules[m] is not None)
print("ok", len(files))
"""


def test_frame_sizes_are_what_pymavlink_packs():
    pytest.importorskip("pymavlink")
    from codegen.telemetry import frame_sizes_pymavlink

    assert frame_sizes() == frame_sizes_pymavlink()
    assert all(frame_sizes()[k] == MAVLINK2_OVERHEAD + n for k, n in PAYLOAD_BYTES.items())


def test_render_needs_no_pymavlink():
    r = subprocess.run([sys.executable, "-c", NO_PYMAVLINK], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")


def test_budget_refuses_telemetry_above_the_radio_air_rate():
    """The UART (960 B/s at 9600 baud, half of it allowed) is not the limit: the radio's air rate is.
    The steady set may use 80 % of it. 2 Hz needs 340.75 B/s worst case (the 1 Hz group and the
    STATUSTEXT budget 111.75, the state and the raw values 114.5 per Hz), under the UART's 480 but over
    80 % of the radio's 300: refused, naming [telemetry] radio_bytes_per_s; the default profile (1 Hz,
    226.25 B/s) fits; a radio fast enough that the UART's share is the limit takes 2 Hz."""
    from codegen.profile import ProfileError, load_profile
    from codegen.telemetry import check_budget, frame_sizes

    p = load_profile()
    b = check_budget(p)
    f = frame_sizes()
    one_hz = f["HEARTBEAT"] + f["SYS_STATUS"] + f["VFR_HUD"] + 0.25 * f["STATUSTEXT"]
    per_hz = f["DEBUG_FLOAT_ARRAY"] + 0.5 * (f["SCALED_PRESSURE"] + f["SERVO_OUTPUT_RAW"])
    assert b["total_bytes_per_s"] == one_hz + per_hz == 226.25
    assert b["radio_bytes_per_s"] == 300.0 and b["radio_share_used"] <= 0.8
    fast = p.with_changes(telemetry={"rate_hz": 2.0})
    with pytest.raises(ProfileError, match=r"radio_bytes_per_s.*lower rate_hz") as e:
        check_budget(fast)
    assert "341 B/s" in str(e.value) and "300 B/s" in str(e.value)
    assert check_budget(fast.with_changes(telemetry={"radio_bytes_per_s": 500}))["total_bytes_per_s"] == one_hz + 2 * per_hz


def test_radio_rate_is_optional_with_the_documented_default(tmp_path):
    """A profile without [telemetry] radio_bytes_per_s gets 300 B/s (docs/sources.md, YL-100 estimate)."""
    from codegen.profile import PROFILE_DIR, ProfileError, load_profile
    from codegen.telemetry import check_budget

    text = (PROFILE_DIR / "paper.toml").read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("radio_bytes_per_s")]
    f = tmp_path / "noradio.toml"
    f.write_text("\n".join(lines) + "\n")
    p = load_profile(f)
    assert p.telemetry["radio_bytes_per_s"] == 300
    check_budget(p)
    with pytest.raises(ProfileError, match="radio_bytes_per_s"):
        check_budget(p.with_changes(telemetry={"rate_hz": 2.0}))
