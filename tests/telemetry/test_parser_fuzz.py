"""FrameParser under hypothesis: arbitrary bytes never make it raise; frames in garbage are recovered exactly.

Frames are built with pymavlink's encoder (any of the messages the vehicle sends, random field values,
random sender and sequence, some signed, some MAVLink 1)."""
import random

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from host.telemetry.scanner import FrameParser

MARKERS = (0xFD, 0xFE)
# 1.5 x the profile's examples (150 by default): the frame splicing and cutting needs many draws
SETTINGS = settings(max_examples=3 * settings.default.max_examples // 2, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

u8, u16, u32 = st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)
f32 = st.floats(width=32)
marker_heavy = st.lists(st.sampled_from([0xFD, 0xFE, 0x00, 0xFF, 0x01, 0x5E]) | u8, max_size=1500).map(bytes)
any_bytes = st.binary(max_size=1500) | marker_heavy
marker_free = st.lists(st.integers(0, 255).filter(lambda b: b not in MARKERS), max_size=120).map(bytes)

MESSAGES = {
    "heartbeat": st.builds(mavlink2.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, st.just(3)),
    "pressure": st.builds(mavlink2.MAVLink_scaled_pressure_message, u32, f32, f32, st.integers(-32768, 32767)),
    "servo": st.builds(mavlink2.MAVLink_servo_output_raw_message, u32, u8, *[u16] * 8),
    "state": st.builds(mavlink2.MAVLink_debug_float_array_message, st.integers(0, 2**64 - 1), st.just(b"ABCSTATE"),
                       u16, st.lists(f32, min_size=13, max_size=13).map(lambda v: v + [0.0] * 45)),
    "statustext": st.builds(mavlink2.MAVLink_statustext_message, st.integers(0, 7),
                            st.binary(max_size=50).map(lambda b: bytes(c % 95 + 32 for c in b))),
    "ack": st.builds(mavlink2.MAVLink_command_ack_message, u16, u8),
}


@st.composite
def frame(draw, v1=False, signed=False):
    """(raw bytes, (sysid, compid, seq)); v1 / signed: a MAVLink 1 HEARTBEAT / a signed frame may come out."""
    sysid, compid, seq = draw(st.integers(1, 255)), draw(u8), draw(u8)
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.seq = seq
    as_v1 = v1 and draw(st.booleans())
    msg = draw(MESSAGES["heartbeat"] if as_v1 else st.sampled_from(sorted(MESSAGES)).flatmap(MESSAGES.get))
    if signed and not as_v1 and draw(st.integers(0, 3)) == 0:
        enc.signing.secret_key = bytes(range(32))
        enc.signing.sign_outgoing = True
        enc.signing.timestamp = draw(st.integers(1, 2**40))
    return bytes(msg.pack(enc, force_mavlink1=as_v1)), (sysid, compid, seq)


def run(data: bytes, cuts: list[int], accept_v1=False, accept_signed=False):
    """Feed data in pieces at the given cut points, then flush."""
    p = FrameParser(accept_v1=accept_v1, accept_signed=accept_signed)
    out, last = [], 0
    for c in sorted(set(c % (len(data) + 1) for c in cuts)):
        out += p.feed(data[last:c])
        last = c
    out += p.feed(data[last:])
    out += p.flush()
    return p, [f.raw for f in out], out


def check_invariants(p, raws, data):
    assert p.pending == 0
    assert p.stats.skipped_bytes + sum(map(len, raws)) == len(data)        # every byte accounted for
    assert p.stats.frames == len(raws)
    dec = mavlink2.MAVLink(None)
    for r in raws:
        assert r[0] in MARKERS
        dec.decode(bytearray(r))                                           # a real frame: raises otherwise


def expected_lost(meta):
    last, lost = {}, 0
    for sysid, compid, seq in meta:
        if (sysid, compid) in last:
            lost += (seq - last[(sysid, compid)] - 1) % 256
        last[(sysid, compid)] = seq
    return lost


@SETTINGS
@given(data=any_bytes, cuts=st.lists(st.integers(0, 2000), max_size=8), v1=st.booleans(), signed=st.booleans())
def test_arbitrary_bytes_never_raise(data, cuts, v1, signed):
    p, raws, _ = run(data, cuts, v1, signed)
    check_invariants(p, raws, data)
    p1, raws1, _ = run(data, [], v1, signed)                               # chunking changes nothing
    assert raws1 == raws and p1.stats.as_dict() == p.stats.as_dict()


@SETTINGS
@given(parts=st.lists(st.tuples(frame(v1=True, signed=True), any_bytes), max_size=6),
       cuts=st.lists(st.integers(0, 9000), max_size=8), v1=st.booleans(), signed=st.booleans())
def test_frames_spliced_with_arbitrary_bytes_never_raise(parts, cuts, v1, signed):
    data = b"".join(f[0] + g for f, g in parts)
    p, raws, _ = run(data, cuts, v1, signed)
    check_invariants(p, raws, data)


def _acceptable(raw: bytes, v1: bool, signed: bool) -> bool:
    return (raw[0] == 0xFD or v1) and (raw[0] == 0xFE or not raw[2] & 1 or signed)


@SETTINGS
@given(parts=st.lists(st.tuples(marker_free, frame(v1=True, signed=True)), min_size=1, max_size=8), tail=marker_free,
       cuts=st.lists(st.integers(0, 3000), max_size=10), v1=st.booleans(), signed=st.booleans())
def test_every_frame_in_marker_free_garbage_is_recovered(parts, tail, cuts, v1, signed):
    parts = [(g, f) for g, f in parts if _acceptable(f[0], v1, signed)]
    data = b"".join(g + f[0] for g, f in parts) + tail
    p, raws, frames = run(data, cuts, v1, signed)
    assert raws == [f[0] for _, f in parts]
    assert p.stats.skipped_bytes == sum(len(g) for g, _ in parts) + len(tail)
    assert (p.stats.crc_errors, p.stats.bad_frames, p.stats.truncated) == (0, 0, 0)
    assert p.stats.lost == expected_lost([f[1] for _, f in parts])
    assert [(m.msg.get_srcSystem(), m.msg.get_srcComponent(), m.msg.get_seq()) for m in frames] == \
        [f[1] for _, f in parts]


@SETTINGS
@given(f=frame(v1=True, signed=True), before=marker_free, after=marker_free)
def test_mavlink1_and_signed_frames_only_when_asked(f, before, after):
    raw = f[0]
    kind = "v1" if raw[0] == 0xFE else ("signed" if raw[2] & 1 else "plain")
    for v1 in (False, True):
        for signed in (False, True):
            _, raws, _ = run(before + raw + after, [], v1, signed)
            want = kind == "plain" or (kind == "v1" and v1) or (kind == "signed" and signed)
            assert raws == ([raw] if want else [])


def _damage_free(raw: bytes) -> bool:
    return not any(b in MARKERS for b in raw[1:])


@SETTINGS
@given(parts=st.lists(st.tuples(marker_free, frame()), min_size=2, max_size=6), which=st.integers(0, 5),
       where=st.integers(0, 10**6), bit=st.integers(0, 7), cuts=st.lists(st.integers(0, 3000), max_size=6))
def test_one_flipped_bit_is_rejected_and_the_rest_kept(parts, which, where, bit, cuts):
    """A single bit error in header fields, payload or checksum: CRC-16 always detects it."""
    which %= len(parts)
    raw = bytearray(parts[which][1][0])
    end = 10 + raw[1] + 2                                 # payload + checksum; not the signature
    positions = [3, 4, 5, 6] + list(range(10, end))       # not marker, length, incompat flags or message id
    raw[positions[where % len(positions)]] ^= 1 << bit
    assume(_damage_free(bytes(raw)))
    data = b"".join(g + (bytes(raw) if i == which else f[0]) for i, (g, f) in enumerate(parts))
    p, raws, _ = run(data, cuts)
    assert raws == [f[0] for i, (_, f) in enumerate(parts) if i != which]
    assert p.stats.crc_errors == 1 and p.stats.bad_frames == 0
    check_invariants(p, raws, data)


@settings(SETTINGS, derandomize=True)   # a cut frame passes its CRC with probability 2^-16: keep the examples fixed
@given(parts=st.lists(st.tuples(marker_free, frame()), min_size=1, max_size=6), which=st.integers(0, 5),
       cut=st.integers(1, 10**6), cuts=st.lists(st.integers(0, 3000), max_size=6))
def test_truncated_frame_does_not_swallow_the_next(parts, which, cut, cuts):
    which %= len(parts)
    raw = parts[which][1][0]
    short = raw[:1 + cut % (len(raw) - 1)]
    assume(_damage_free(short))
    data = b"".join(g + (short if i == which else f[0]) for i, (g, f) in enumerate(parts))
    p, raws, _ = run(data, cuts)
    assert raws == [f[0] for i, (_, f) in enumerate(parts) if i != which]
    assert p.stats.crc_errors + p.stats.bad_frames + p.stats.truncated == 1
    check_invariants(p, raws, data)


@SETTINGS
@given(parts=st.lists(st.tuples(any_bytes, frame()), min_size=1, max_size=5), tail=any_bytes)
def test_noise_with_frame_markers_does_not_eat_intact_frames(parts, tail):
    """Noise with 0xFD in it: each false start is rejected (needs a known 24-bit id and a CRC match) and
    scanning resumes one byte later, so the intact frames all come through."""
    data = b"".join(g + f[0] for g, f in parts) + tail
    _, raws, _ = run(data, [])
    assert raws == [f[0] for _, f in parts]


def test_damaged_stream_with_marker_noise_fixed_seeds():
    """Flipped, truncated frames and noise bursts with frame markers; every intact frame, no damaged one."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for seed in range(4):
        rng = random.Random(seed)
        data, intact, n_damaged = bytearray(), [], 0
        for k in range(300):
            vals = [rng.uniform(-5, 5) for _ in range(13)] + [0.0] * 45
            raw = mavlink2.MAVLink_debug_float_array_message(k, b"ABCSTATE", 1, vals).pack(enc)
            enc.seq = (enc.seq + 1) % 256
            r = rng.random()
            if r < 0.1:
                bad = bytearray(raw)
                bad[rng.randrange(10, len(raw))] ^= 1 << rng.randrange(8)
                data += bad
                n_damaged += 1
            elif r < 0.2:
                data += raw[:rng.randrange(1, len(raw) - 1)]
                n_damaged += 1
            else:
                data += raw
                intact.append(raw)
            if rng.random() < 0.2:
                data += bytes(rng.choice((0xFD, 0xFD, 0xFE, rng.randrange(256))) for _ in range(rng.randrange(300)))
        p, raws, _ = run(bytes(data), [rng.randrange(len(data)) for _ in range(50)])
        assert raws == intact
        assert p.stats.crc_errors + p.stats.bad_frames + p.stats.truncated >= n_damaged
        check_invariants(p, raws, bytes(data))
