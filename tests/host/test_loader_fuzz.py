"""Issue 25: the Python readers of outside files under Hypothesis - the profile, plant and distribution loaders
and the .tlog replay - each fed mutations of a real file (lines dropped, duplicated or cut, values replaced by
other types, NaN, huge numbers, bytes inserted, the file truncated) and arbitrary bytes. Each either gives a valid
result or refuses with the project's error type (AbcDepthError, or TelemetryError for the telemetry tools) and a
message of one line; nothing else (no traceback of another type). The logger's frame scanner has its own
(tests/telemetry/test_parser_fuzz.py)."""
import itertools
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m2

from codegen.errors import AbcDepthError
from codegen.profile import PROFILE_DIR, load_profile
from host.plant import PLANT_DIR, load_plant
from host.sweep.dist import SWEEP_DIR, load_distribution
from host.telemetry.errors import TelemetryError
from host.telemetry.replay import replay_tlog

PROJECT_ERRORS = (AbcDepthError, TelemetryError)
_names = itertools.count()

VALUES = st.one_of(
    st.integers(-10**12, 10**12).map(str), st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "-0.0", "1e308", "1e-320", "0", "-1", "true", "false", '""', "[]", "{}",
                     '"paper"', "[1, 2]", '["a", 3]', "{ a = 1 }", "1979-05-27", "0x10"]),
    st.text(max_size=12).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
)


@st.composite
def mutated(draw, text: str) -> bytes:
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup", "value", "value", "value", "cut", "bytes"]))
        if op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "value" and "=" in lines[i]:
            lines[i] = lines[i].split("=", 1)[0] + "= " + draw(VALUES)
        elif op == "cut":
            lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))]
        elif op == "bytes":
            lines[i] += draw(st.text(max_size=6))
    raw = "\n".join(lines).encode("utf-8", "replace")
    if draw(st.booleans()) and draw(st.booleans()):
        raw = raw[:draw(st.integers(0, len(raw)))].decode("utf-8", "ignore").encode()
    return raw


def refused_in_one_line(load, path):
    try:
        load(path)
    except PROJECT_ERRORS as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, repr(msg)
        return True
    return False


def write(tmp_path_factory, raw: bytes, suffix: str):
    p = tmp_path_factory.getbasetemp() / f"fuzz-{next(_names)}{suffix}"
    p.write_bytes(raw)
    return p


TEXT = st.text(max_size=300).map(lambda t: t.encode("utf-8", "replace"))
PROFILE = (PROFILE_DIR / "paper.toml").read_text()
PLANT = (PLANT_DIR / "paper_vehicle.toml").read_text()
DIST = (SWEEP_DIR / "default.toml").read_text()


@settings(max_examples=2 * settings.default.max_examples)
@given(raw=mutated(PROFILE) | TEXT)
def test_profile_loader_takes_or_refuses_in_one_line(tmp_path_factory, raw):
    refused_in_one_line(load_profile, write(tmp_path_factory, raw, ".toml"))


@settings(max_examples=2 * settings.default.max_examples)
@given(raw=mutated(PLANT) | TEXT)
def test_plant_loader_takes_or_refuses_in_one_line(tmp_path_factory, raw):
    refused_in_one_line(load_plant, write(tmp_path_factory, raw, ".toml"))


@settings(max_examples=2 * settings.default.max_examples)
@given(raw=mutated(DIST) | TEXT)
def test_distribution_loader_takes_or_refuses_in_one_line(tmp_path_factory, raw):
    p = write(tmp_path_factory, raw, ".toml")
    try:
        d = load_distribution(p)
    except PROJECT_ERRORS as exc:
        assert str(exc) and "\n" not in str(exc), repr(str(exc))
        return
    for i in range(2):                       # a distribution taken draws plants, or refuses them in one line
        refused_in_one_line(lambda _: d.plant(1, i), None)


@pytest.mark.parametrize("load", [load_profile, load_plant, load_distribution], ids=["profile", "plant", "dist"])
def test_a_file_that_is_not_utf8_is_refused_in_one_line(tmp_path, load):
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'name = "caf\xe9"\n')
    assert refused_in_one_line(load, p)


def _tlog() -> bytes:
    """A short real .tlog: 8-byte big-endian microseconds, then the frame, as MAVProxy and abcdepth log write."""
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [m2.MAVLink_heartbeat_message(12, 3, 0, 2, 3, 3),
            m2.MAVLink_debug_float_array_message(1000, b"ABCSTATE", 1, [0.5, 0.5, 0.0] + [0.0] * 55),
            m2.MAVLink_statustext_message(6, b"ABC: depth control"),
            m2.MAVLink_servo_output_raw_message(1000, 0, 1500, 0, 0, 0, 0, 0, 0, 0)]
    out = b""
    for k, m in enumerate(msgs * 3):
        out += struct.pack(">Q", 1_700_000_000_000_000 + 20_000 * k) + m.pack(mav)
    return out


TLOG = _tlog()


@st.composite
def mutated_bytes(draw, raw: bytes) -> bytes:
    b = bytearray(raw)
    for _ in range(draw(st.integers(1, 8))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        i = draw(st.integers(0, max(0, len(b) - 1)))
        if op == "flip" and b:
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del b[i:i + draw(st.integers(1, 8))]
        else:
            del b[i:]
    return bytes(b)


@settings(max_examples=2 * settings.default.max_examples)
@given(raw=mutated_bytes(TLOG) | st.binary(max_size=400))
def test_tlog_replay_takes_or_refuses_in_one_line_and_writes_only_on_success(tmp_path_factory, raw):
    p = write(tmp_path_factory, raw, ".tlog")
    out = p.with_suffix(".csv")
    try:
        summary = replay_tlog(p, out)
    except PROJECT_ERRORS as exc:
        assert str(exc) and "\n" not in str(exc), repr(str(exc))
        assert not out.exists()                                   # nothing half-written
        assert not list(out.parent.glob(f".{out.name}.*.part"))
        return
    assert out.is_file() and out.read_text().splitlines()[0].startswith(summary_header())
    assert summary is not None


def summary_header() -> str:
    from host.telemetry.writers import CSV_HEADER

    return CSV_HEADER.split(",")[0] if isinstance(CSV_HEADER, str) else str(CSV_HEADER[0])
