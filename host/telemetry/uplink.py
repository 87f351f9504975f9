"""The uplink: set-point, arm and disarm commands, each sent until its COMMAND_ACK settles it.

Reliability: a command is resent with backoff until acked (ACK_TIMEOUTS_S: 0.3 s, growing by 1.25
to at most 1.5 s, ACK_TRIES sends in about 6 s); every resend is the same command to the vehicle,
which acts on it once and acks each copy (COMMAND_LONG: the same parameters with confirmation =
the try number; a set-point: the same time_boot_ms, fixed at the first send).  Because every copy
is acked, a late ack of the previous command can arrive while the next one waits: the firmware
tags its acks (COMMAND_ACK.result_param2 = `ack_tag`: the set-point's time_boot_ms, 1 for a
disarm, 2 for an arm) and an ack with another non-zero tag does not settle the current command
(a vehicle that leaves result_param2 at 0 is taken at its word, as before)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .protocol import CMD_ARM_DISARM, CMD_CALIBRATION, MSG_ID_SETPOINT, SETPOINT_TYPE_MASK, mavlink2

ACK_TRIES = 8
ACK_TIMEOUTS_S = tuple(min(0.3 * 1.25 ** k, 1.5) for k in range(ACK_TRIES))   # wait after each send
ACK_TIMEOUT_S = ACK_TIMEOUTS_S[0]


@dataclass
class Command:
    kind: str                    # "setpoint", "arm", "disarm", "cal-start" or "cal-abort"
    value: float | None = None   # the depth for "setpoint", m (down positive)
    result: str = "not sent"     # accepted, or MAV_RESULT name without the prefix, "no ack", "not sent"
    tries: int = 0
    time_boot_ms: int | None = None   # set-point: fixed at the first send, the vehicle's retry mark
    first_sent: float | None = None   # monotonic time of the first send
    settled: float | None = None      # monotonic time of the ack that settled it

    @property
    def ack_command(self) -> int:
        if self.kind.startswith("cal-"):
            return CMD_CALIBRATION
        return MSG_ID_SETPOINT if self.kind == "setpoint" else CMD_ARM_DISARM

    @property
    def ack_tag(self) -> int:
        """What the firmware puts in COMMAND_ACK.result_param2 for this command (0 before it is sent):
        1 + param1 for arm/disarm and the calibration's start/abort."""
        if self.kind == "setpoint":
            return self.time_boot_ms or 0
        return 2 if self.kind in ("arm", "cal-start") else 1

    def describe(self) -> str:
        names = {"cal-start": "calibration start", "cal-abort": "calibration abort"}
        return f"set-point {self.value:g} m" if self.kind == "setpoint" else names.get(self.kind, self.kind)

    def as_dict(self) -> dict:
        return {"command": self.kind, "value": self.value, "result": self.result, "tries": self.tries}


def encode_command(mav, cmd: Command, time_boot_ms: int, target: tuple[int, int]) -> bytes:
    """One uplink frame for cmd (its try number in COMMAND_LONG.confirmation, as the spec asks)."""
    ts, tc = target
    if cmd.kind == "setpoint":
        if cmd.time_boot_ms is None:   # >= 1 and < 2^31: it is also the ack's tag (an int32, 0 = none)
            cmd.time_boot_ms = max(1, time_boot_ms & 0x7FFFFFFF)
        msg = mavlink2.MAVLink_set_position_target_local_ned_message(
            cmd.time_boot_ms, ts, tc, mavlink2.MAV_FRAME_LOCAL_NED, SETPOINT_TYPE_MASK,
            0.0, 0.0, float(cmd.value), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        msg = mavlink2.MAVLink_command_long_message(ts, tc, cmd.ack_command, min(cmd.tries, 255),
                                                    1.0 if cmd.kind in ("arm", "cal-start") else 0.0, 0, 0, 0, 0, 0, 0)
    raw = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return raw


class CommandQueue:
    """Sends the commands one after another; each waits ACK_TIMEOUT_S for its COMMAND_ACK, ACK_TRIES sends.

    A refused or unanswered command stops the queue: the ones after it are not sent."""

    def __init__(self, commands: list[Command], target: tuple[int, int]) -> None:
        self.commands, self.target = list(commands), target
        self._i, self._sent_at, self._wait = 0, None, ACK_TIMEOUTS_S[0]

    @property
    def current(self) -> Command | None:
        return self.commands[self._i] if self._i < len(self.commands) else None

    @property
    def done(self) -> bool:
        return self.current is None

    @property
    def failed(self) -> bool:
        return any(c.result not in ("accepted", "not sent") for c in self.commands)

    def tick(self, now: float, send: Callable[[Command], None]) -> Command | None:
        """Send or resend; returns the command if it just gave up on it."""
        c = self.current
        if c is None or (self._sent_at is not None and now - self._sent_at < self._wait):
            return None
        if c.tries >= ACK_TRIES:
            c.result = "no ack"
            self._i = len(self.commands)
            return c
        send(c)
        if c.first_sent is None:
            c.first_sent = now
        self._wait = ACK_TIMEOUTS_S[min(c.tries, ACK_TRIES - 1)]
        c.tries += 1
        self._sent_at = now
        return None

    def on_ack(self, msg, now: float) -> Command | None:
        """A COMMAND_ACK from the vehicle; returns the command it settled."""
        c = self.current
        if c is None or c.tries == 0 or msg.get_srcSystem() != self.target[0] or msg.command != c.ack_command:
            return None
        tag = getattr(msg, "result_param2", 0) or 0
        if tag and tag != c.ack_tag:      # a late ack of an earlier command of the same kind
            return None
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            self._sent_at = now
            return None
        c.settled = now
        if msg.result == mavlink2.MAV_RESULT_ACCEPTED:
            c.result = "accepted"
            self._i += 1
        else:
            e = mavlink2.enums["MAV_RESULT"].get(msg.result)
            c.result = e.name.removeprefix("MAV_RESULT_") if e else f"result {msg.result}"
            self._i = len(self.commands)
        self._sent_at = None
        return c
