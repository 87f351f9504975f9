"""The calibration record's layout and its budget (codegen/calibration.py RECORD_*, codegen/telemetry.py)."""
import random
import re

import pytest

from codegen import calibration as cal
from codegen.generate import render
from codegen.profile import PROFILE_DIR, ProfileError, load_profile
from codegen.telemetry import _record_layout, budget, calibration_record, check_budget, frame_sizes_pymavlink, \
    record_frame_bytes

PROFILES = sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


@pytest.mark.parametrize("name", PROFILES)
def test_the_calibrating_set_fits_the_radio_and_replaces_the_state_array(name):
    p = load_profile(name)
    b = check_budget(p)["calibrating"]
    assert "DEBUG_FLOAT_ARRAY" not in b["messages"] and "CALREC" in b["messages"]
    assert b["total_bytes_per_s"] <= min(b["radio_bytes_per_s"], b["allowed_bytes_per_s"])
    lay = calibration_record(p)
    # the smallest decimation that fits: one less does not
    if lay["decim"] > 1:
        worse = budget(p, calibrating=_record_layout(p, lay["decim"] - 1))
        assert worse["total_bytes_per_s"] > min(worse["radio_bytes_per_s"], worse["allowed_bytes_per_s"])
    assert 1 <= lay["per_frame"] <= cal.RECORD_MAX_PER_FRAME
    h = render(p)["abc_calib.h"]
    assert f"#define CAL_REC_DECIM {lay['decim']}u" in h and f"#define CAL_REC_PER_FRAME {lay['per_frame']}u" in h
    entries = [(int(d), int(u)) for d, u in re.findall(r"\{ (\d+)u, \(?(-?\d+)\)? \}", h)]
    assert entries == cal.table(p)


def test_paper_records_every_period_paper50_every_second():
    assert calibration_record(load_profile("paper"))["decim"] == 1
    assert calibration_record(load_profile("paper"))["per_frame"] == 20
    assert calibration_record(load_profile("paper50"))["decim"] == 2
    # 1 Hz: the steady set 226.25 B/s less the 84 B/s state array plus the record's 132-byte frame per second
    assert budget(load_profile("paper"), calibrating=True)["total_bytes_per_s"] == 274.25


def test_a_record_frame_is_the_size_pymavlink_packs():
    from pymavlink.dialects.v20 import common as m

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    for n in (1, 20, cal.RECORD_MAX_PER_FRAME):
        data = [float(2**24 - 1)] * (len(cal.RECORD_HEADER) + n)
        msg = m.MAVLink_debug_float_array_message(2**63, cal.RECORD_NAME.encode(), cal.RECORD_ARRAY_ID,
                                                  data + [0.0] * (58 - len(data)))
        assert len(msg.pack(mav)) == record_frame_bytes(n)
    assert frame_sizes_pymavlink()["HEARTBEAT"] == 21


def test_a_record_that_cannot_fit_is_refused_naming_the_radio():
    p = load_profile("paper").with_changes(telemetry={"rate_hz": 0.2})
    normal = budget(p)["total_bytes_per_s"]
    worst = budget(p, calibrating=_record_layout(p, cal.RECORD_MAX_DECIM))["total_bytes_per_s"]
    assert worst > normal                     # the tightest record still costs more than the state array
    q = p.with_changes(telemetry={"radio_bytes_per_s": (normal + worst) / 2})
    # (a profile like q is refused first by the steady rule, 80 % of the link, which leaves the record room:
    # with the bundled numbers the record's own refusal is reached only through calibration_record)
    with pytest.raises(ProfileError, match=r"radio_bytes_per_s") as e:
        calibration_record(q)
    assert "calibration record" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ProfileError, match=r"80%"):
        render(q)


def test_words_round_trip_and_carry_a_jump():
    rng = random.Random(5)
    z = [1_750_000]
    for _ in range(300):
        z.append(z[-1] + rng.randint(-30_000, 30_000))
    z[150] += 200_000                         # a 0.2 m step: more than one word's 41 mm
    pwm = [rng.randint(1435, 1532) for _ in z]
    base = cal._div_round(1_750_000, cal.RECORD_DEPTH_UM)
    words, q = cal.record_words_encode(base, z, pwm)
    assert all(0 <= w < 2**24 for w in words)
    depths, us = cal.record_words_decode(base, words)
    assert us == pwm and depths[-1] == q
    err = [abs(d * cal.RECORD_DEPTH_UM - zz) for d, zz in zip(depths, z)]
    assert max(err[:150]) <= cal.RECORD_DEPTH_UM // 2
    assert max(err[150:]) > 40_000 and max(err[160:]) <= cal.RECORD_DEPTH_UM // 2   # carried, then caught up


def test_a_pwm_band_beyond_the_records_pwm_field_is_refused_at_generation():
    """neutral + u_cr must fit the record's PWM bits: one line naming [thruster], not a compile error."""
    import math

    from codegen import calibration as cal
    from codegen.generate import render
    from codegen.profile import ProfileError, load_profile

    p = load_profile("paper")
    hi = float((1 << cal.RECORD_PWM_BITS) - 2000)           # neutral 2000: the band's top at 2^11 µs, just past the field
    bad = p.with_changes(thruster={"neutral_us": 2000.0, "saturation_us": [p.u_cl, hi]})
    assert 2000 + math.floor(bad.u_cr) == 1 << cal.RECORD_PWM_BITS
    with pytest.raises(ProfileError, match=r"\[thruster\] neutral_us \+ saturation_us high end") as e:
        render(bad)
    assert "\n" not in str(e.value)
    render(p.with_changes(thruster={"neutral_us": 2000.0, "saturation_us": [p.u_cl, hi - 1.0]}))  # the last that fits
