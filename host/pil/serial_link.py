"""`abcdepth pil --port PORT`: the generated step on the board (the image of `make pil-image`), checked
against the law's Python twin, over the board's serial port.

The protocol (firmware_stm32/pil/pil_serial.c; docs/pil.md "PIL over the serial port"): requests and
replies in MAVLink 2 TUNNEL frames, one request in flight; a reply that does not come within
`timeout` s makes the PC send the same request again (same sequence number: the board answers a
repeated request from its stored reply and does not run it twice). pymavlink parses the replies
(CRC-16/MCRF4XX with the message's CRC_EXTRA; a frame cut by a lost byte or with a changed byte fails
it and is dropped, and the parser finds the next frame's start).

The run: the inputs and run structure of `abcdepth verify` (closed loops on random plants, then
adversarial sequences, the tunable gains set inside their boxes at each run's start and at random
points; host/verify.py), the closed loop driven by the twin's PWM. At each run's start the board's
abc_init is checked (CRC-32 of its state against the twin's), then the twin's state (with the gains)
is written to the board (a state snapshot). Each STEPS request carries up to 14 steps' inputs; the
reply has every step's PWM and DWT cycles and the CRC-32 of the state after the last one, compared
with the twin's. Every `full_every` requests, and on any difference, the whole state is read back and
compared field by field (the LSB difference). At 115200 baud a request and its reply are about 270
bytes, so 14 steps cost 24 ms of link time; the whole state (172 B for the paper ABC) every step would
cost 14 times more, hence the hash every request and the full state every `full_every`.
"""
from __future__ import annotations

import json
import random
import statistics
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from codegen.profile import Profile, ProfileError
from codegen.variants import variant_for

PAYLOAD_TYPE = 0xA7C1
OP_INFO, OP_INIT, OP_STATE_WRITE, OP_STATE_READ, OP_STEPS, OP_ERROR = 1, 2, 3, 4, 5, 0x7F
MAGIC = b"PIL2"
CHUNK = 112
PC_SYSID, PC_COMPID, BOARD_COMPID = 255, 190, 191


class LinkStopped(ProfileError):
    """No valid reply for `give_up` s (the partial result is kept by the caller)."""


class Link:
    """Request/reply over a pyserial port (a device, a pty, socket://)."""

    def __init__(self, ser, timeout: float = 1.0, give_up: float = 20.0):
        from pymavlink.dialects.v20 import common

        self.ser, self.timeout, self.give_up = ser, timeout, give_up
        self.tx = common.MAVLink(None, srcSystem=PC_SYSID, srcComponent=PC_COMPID)
        self.rx = common.MAVLink(None)
        self.rx.robust_parsing = True
        self.seq = random.Random().randrange(1, 1 << 30)   # a new run never matches the board's last request
        self.requests = self.resent = self.stale = 0
        self.heartbeats = 0
        self.resent_ops: dict[str, int] = {}

    @property
    def bad_frames(self) -> int:
        return self.rx.total_receive_errors

    def _frame(self, op: int, body: bytes) -> bytes:
        p = bytes([op]) + struct.pack("<I", self.seq) + body
        m = self.tx.tunnel_encode(1, BOARD_COMPID, PAYLOAD_TYPE, len(p), list(p.ljust(128, b"\0")))
        return m.pack(self.tx)

    def request(self, op: int, body: bytes = b"", what: str = "") -> bytes:
        """Send a request and return its reply's body (after op and seq); resend on timeout."""
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        frame = self._frame(op, body)
        self.requests += 1
        t_last_ok = time.monotonic()
        while True:
            self.ser.write(frame)
            t_sent = time.monotonic()
            while time.monotonic() - t_sent < self.timeout:
                data = self.ser.read(max(1, self.ser.in_waiting))
                if not data:
                    continue
                for m in self.rx.parse_buffer(data) or []:
                    t = m.get_type()
                    if t == "HEARTBEAT":
                        self.heartbeats += 1
                        continue
                    if t != "TUNNEL" or m.payload_type != PAYLOAD_TYPE:
                        continue
                    p = bytes(m.payload[:m.payload_length])
                    if len(p) < 5 or struct.unpack("<I", p[1:5])[0] != self.seq:
                        self.stale += 1            # the answer to a request already answered (resent)
                        continue
                    if p[0] == (OP_ERROR | 0x80):
                        raise ProfileError(f"pil: the board refused request {what or op} (a PIL image of another "
                                           f"protocol version? rebuild it: make pil-image)")
                    if p[0] != (op | 0x80):
                        self.stale += 1
                        continue
                    return p[5:]
            if self.heartbeats and op == OP_INFO:
                raise ProfileError(f"pil: --port {getattr(self.ser, 'port', '')}: the board sends HEARTBEATs, it runs "
                                   f"the flight image, not the PIL image; flash make pil-image's image "
                                   f"(docs/pil.md \"Going to the real board\")")
            if time.monotonic() - t_last_ok > self.give_up:
                raise LinkStopped(f"no reply to {what or op} for {self.give_up:g} s")
            self.resent += 1
            self.resent_ops[what or str(op)] = self.resent_ops.get(what or str(op), 0) + 1


@dataclass
class PilSerialResult:
    port: str
    profile: str
    steps: int = 0
    runs: int = 0
    max_lsb_diff: int = 0
    cycles: list = field(default_factory=list)
    state_checks: int = 0              # CRC-32 comparisons of the whole state
    full_reads: int = 0                # whole states read back and compared field by field
    init_checks: int = 0
    gain_changes: int = 0
    mismatch: dict | None = None
    stopped: str | None = None         # why the run ended early (the link stopped), else None
    link: dict = field(default_factory=dict)
    board: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        c = self.cycles
        out = {"port": self.port, "profile": self.profile, "steps": self.steps, "runs": self.runs,
               "max_lsb_diff": self.max_lsb_diff, "state_checks": self.state_checks, "full_reads": self.full_reads,
               "init_checks": self.init_checks, "gain_changes": self.gain_changes, "link": self.link,
               "board": self.board, "complete": self.stopped is None and self.mismatch is None}
        if c:
            out["cycles_per_step"] = {"min": min(c), "median": int(statistics.median_low(c)), "max": max(c)}
        if self.mismatch:
            out["mismatch"] = self.mismatch
        if self.stopped:
            out["stopped"] = self.stopped
        return out


class StateCodec:
    """The twin's state <-> abc_state_t's bytes (the variant's field order and C types, as host/pil/adapters.py)."""

    CODE = {"int32_t": "i", "uint32_t": "I", "float": "f"}

    def __init__(self, profile: Profile, design):
        v = variant_for(profile)
        self.fields = v.state_fields(profile, design)
        fmt = "<" + "".join(self.CODE[f.ctype] * (f.length or 1) for f in self.fields)
        self.st = struct.Struct(fmt)
        self.size = self.st.size
        self._type = None

    def pack(self, s) -> bytes:
        vals = []
        for f in self.fields:
            x = getattr(s, f.name)
            vals += list(x) if f.length else [x]
        return self.st.pack(*vals)

    def unpack(self, raw: bytes, like):
        w = self.st.unpack(raw)
        vals, i = {}, 0
        for f in self.fields:
            n = f.length or 1
            vals[f.name] = tuple(w[i:i + n]) if f.length else w[i]
            i += n
        return type(like).from_values(vals)


def _lsb(variant, a, b) -> int:
    """Largest difference between two states, in the variant's unit (LSB; for float32, ulp)."""
    from codegen.fixedpoint import f32_bits_of

    worst = 0
    for k, x in a.as_dict().items():
        y = b.as_dict()[k]
        xs, ys = (list(x), list(y)) if isinstance(x, (tuple, list)) else ([x], [y])
        for p, q in zip(xs, ys):
            if isinstance(p, float) or isinstance(q, float) or variant.sig_ctype == "float":
                d = abs(_ordered(f32_bits_of(float(p))) - _ordered(f32_bits_of(float(q))))
            else:
                d = abs(int(p) - int(q))
            worst = max(worst, d)
    return worst


def _ordered(bits: int) -> int:
    return bits if bits < 0x80000000 else 0x80000000 - bits


class PilSession:
    """The board behind `link`, checked against the twin of `profile`."""

    def __init__(self, profile: Profile, link: Link, port: str):
        from .serial_build import generated_hash

        self.p, self.link = profile, link
        self.v = variant_for(profile)
        self.hash, self.d = generated_hash(profile)
        self.twin = self.v.twin(profile, self.d)
        self.codec = StateCodec(profile, self.d)
        self.res = PilSerialResult(port, profile.name)

    def hello(self) -> dict:
        r = self.link.request(OP_INFO, what="INFO")
        if len(r) < 44 or r[:4] != MAGIC:
            raise ProfileError(f"pil: the board's reply is not this PIL protocol ({r[:4]!r}); flash make pil-image's image")
        size, steps_max, cyc_on = struct.unpack("<HBB", r[4:8])
        hclk = struct.unpack("<I", r[8:12])[0]
        bhash, bsha = r[12:28].decode(errors="replace"), r[28:44].decode(errors="replace")
        info = {"state_bytes": size, "steps_per_request": steps_max, "cyccnt": bool(cyc_on), "hclk_hz": hclk,
                "sources_hash": bhash, "profile_sha256": bsha}
        self.res.board = info
        if bhash != self.hash:
            raise ProfileError(f"pil: the board's controller is another build (generated sources {bhash}, this PC's "
                               f"--profile {self.p.name} gives {self.hash}, profile sha256 "
                               f"{bsha}.. vs {self.p.sha256[:16]}..); flash make pil-image PROFILE={self.p.name} or give "
                               f"the profile it was built from")
        if size != self.codec.size:
            raise ProfileError(f"pil: the board's abc_state_t is {size} bytes, the twin's layout {self.codec.size}; "
                               f"rebuild the image (make pil-image)")
        self.steps_max = steps_max
        return info

    def _write_state(self, s) -> None:
        raw = self.codec.pack(s)
        crc = None
        for off in range(0, len(raw), CHUNK):
            part = raw[off:off + CHUNK]
            crc = struct.unpack("<I", self.link.request(OP_STATE_WRITE, struct.pack("<HB", off, len(part)) + part,
                                                        what="STATE_WRITE")[:4])[0]
        if crc != zlib.crc32(raw):
            raise ProfileError("pil: the state written to the board does not read back (CRC); check the link")

    def _read_state(self) -> bytes:
        raw = b""
        while len(raw) < self.codec.size:
            n = min(CHUNK, self.codec.size - len(raw))
            r = self.link.request(OP_STATE_READ, struct.pack("<HB", len(raw), n), what="STATE_READ")
            raw += r[3:3 + r[2]]
        return raw

    def _compare_full(self, sp, run: str, step: int) -> bool:
        got = self.codec.unpack(self._read_state(), sp)
        self.res.full_reads += 1
        d = _lsb(self.v, sp, got)
        self.res.max_lsb_diff = max(self.res.max_lsb_diff, d)
        if d == 0:
            return True
        a, b = sp.as_dict(), got.as_dict()
        key = next(k for k in a if a[k] != b[k])
        self.res.mismatch = {"run": run, "step": step, "signal": key, "values": {
            self.v.twin_label: self.v.plain(a[key]), "c_board": self.v.plain(b[key])}, "lsb": d}
        return False

    def run(self, steps: int, seed: int = 1, runs: int | None = None, full_every: int = 50, progress=None) -> PilSerialResult:
        from host.verify import GAIN_CHANGE_P, adversarial_inputs, closed_loop_inputs, draw_gain

        res, link, twin, p = self.res, self.link, self.twin, self.p
        rng, grng = random.Random(seed), random.Random(f"gains/{seed}")
        tun = twin.tunables
        runs = min(runs or max(2, min(40, steps // 2000)), steps)
        per = max(1, steps // runs)
        n_adv = max(1, runs // 4)
        nreq = 0
        for ri in range(runs):
            n = per if ri < runs - 1 else steps - per * (runs - 1)
            adversarial = ri >= runs - n_adv
            name = f"{'adversarial' if adversarial else 'closed-loop'}#{ri}"
            sp = twin.init()
            crc = struct.unpack("<I", link.request(OP_INIT, what="INIT")[:4])[0]
            res.init_checks += 1
            if crc != zlib.crc32(self.codec.pack(sp)) and not self._compare_full(sp, name, -1):
                return res                         # abc_init on the board differs from the twin's init
            if tun:
                ok, sp = twin.tunable_set(sp, (i := grng.randrange(len(tun))), draw_gain(grng, tun[i]))
                res.gain_changes += ok
                self._write_state(sp)
            gen = adversarial_inputs(p, rng, n) if adversarial else closed_loop_inputs(p, rng, n)
            k = 0
            zin = next(gen, None)
            while zin is not None:
                batch, pwms = [], []
                while zin is not None and len(batch) < self.steps_max:
                    batch.append(zin)
                    sp = twin.step(sp, *zin)
                    pwms.append(int(sp.pwm) if self.v.sig_ctype != "float" else sp.pwm)
                    try:
                        zin = gen.send(sp.pwm) if not adversarial else next(gen)
                    except StopIteration:
                        zin = None
                body = bytes([len(batch)]) + b"".join(struct.pack("<ii", z, zd) for z, zd in batch)
                r = link.request(OP_STEPS, body, what="STEPS")
                cnt = r[0]
                outs = [struct.unpack("<iI", r[1 + 8 * i: 9 + 8 * i]) for i in range(cnt)]
                crc = struct.unpack("<I", r[1 + 8 * cnt: 5 + 8 * cnt])[0]
                res.cycles += [c for _, c in outs]
                res.state_checks += 1
                nreq += 1
                # the PWM of every step (an integer on the board; a float32 law's is compared through the CRC)
                same_pwm = self.v.sig_ctype == "float" or [o for o, _ in outs] == pwms
                if cnt != len(batch) or crc != zlib.crc32(self.codec.pack(sp)) or not same_pwm or nreq % full_every == 0:
                    if not self._compare_full(sp, name, k + len(batch) - 1):
                        res.steps += len(batch)
                        res.runs = ri + 1
                        return res
                k += len(batch)
                res.steps += len(batch)
                if tun and grng.random() < 1 - (1 - GAIN_CHANGE_P) ** len(batch):
                    ok, sp = twin.tunable_set(sp, (i := grng.randrange(len(tun))), draw_gain(grng, tun[i]))
                    res.gain_changes += ok
                    self._write_state(sp)
                if progress:
                    progress(res)
            res.runs = ri + 1
        return res

    def link_counts(self) -> dict:
        lk = self.link
        return {"requests": lk.requests, "resent": lk.resent, "resent_by_request": lk.resent_ops,
                "stale_replies": lk.stale, "bad_frames": lk.bad_frames}


def open_port(port: str, baud: int):
    import serial

    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=0.05)
    except (serial.SerialException, ValueError, OSError) as exc:
        raise ProfileError(f"pil: --port {port}: cannot open it ({exc}); give the board's serial device "
                           f"(/dev/ttyUSB0, /dev/ttyACM0) or the pty abcdepth board --pty printed") from None


def cycles_figure(cycles: list, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    lo, hi = min(cycles), max(cycles)
    ax.hist(cycles, bins=min(80, max(1, hi - lo + 1)), color="tab:blue", log=True)   # log: rare slow steps show
    med = statistics.median_low(cycles)
    for x, lab in ((lo, "min"), (med, "median"), (hi, "max")):
        ax.axvline(x, color="k", lw=0.8, ls="--")
        ax.annotate(f"{lab} {x}", (x, ax.get_ylim()[1] * 0.9), rotation=90, fontsize=7, ha="right")
    ax.set_xlabel("DWT_CYCCNT cycles per abc_step")
    ax.set_ylabel("steps (log scale)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(res: PilSerialResult, out: Path | None, title: str) -> list[Path]:
    if out is None:
        return []
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "pil.json"]
    paths[0].write_text(json.dumps(res.as_json(), indent=1) + "\n")
    if res.cycles:
        cycles_figure(res.cycles, out / "pil_cycles.png", title)
        paths.append(out / "pil_cycles.png")
    return paths
