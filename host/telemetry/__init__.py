"""Telemetry logger: the vehicle's MAVLink 2 stream from a serial radio -> CSV (+ a MAVProxy .tlog).

The pieces, usable on their own (each name importable from host.telemetry too):

- protocol: ids, the ABCSTATE layout (read from codegen/telemetry.py), the uplink's ids, framing.
- scanner.FrameParser: raw bytes in, good frames out. Never raises on any input. It frames the
  stream itself and hands each candidate frame to pymavlink's decoder (MAVLink.decode: CRC with
  CRC_EXTRA, payload unpacking). On a rejected candidate it drops one byte and scans again,
  so a damaged or truncated frame never swallows the intact frame behind it (pymavlink's own
  stream parser, parse_char/parse_buffer, consumes the damaged frame's declared length and
  loses the next frame with it).
- writers.StateRows: one CSV row per ABCSTATE frame, with the latest SCALED_PRESSURE and
  SERVO_OUTPUT_RAW; writers.RecordFile: an output file written one whole record per write() call
  (a SIGKILL can still cut the last one; readers take writers.whole_lines).
- uplink.Command / encode_command / CommandQueue: the uplink (set-point, arm, disarm) and its
  COMMAND_ACK matching.
- link.TelemetryLogger: the live loop (port, reconnect with backoff, status line, uplink, outputs).
- signing: MAVLink 2 signing: the key file (keygen, read_key), the firmware's key header, the
  downlink's SignatureCheck; lossy: a damaged radio link (CorruptingRelay, uplink_trial).
- replay.replay_tlog: a .tlog back into the same CSV, read through pymavlink.mavutil.
- plot.plot_log: a CSV as one figure; cli: the `abcdepth log` / `abcdepth plot` subcommands
  (`python -m host.telemetry log ...` runs them without host/cli.py).

Importing the package itself is cheap (no pymavlink, pyserial or matplotlib until a name is used),
so host/cli.py can register the subcommands for every command line.
"""
from __future__ import annotations

import importlib

_HOME = {
    "TelemetryError": "errors",
    "STATE_FIELDS": "protocol", "SETPOINT_TYPE_MASK": "protocol", "MODE_NAMES": "protocol",
    "Frame": "scanner", "FrameParser": "scanner", "ParserStats": "scanner", "SeqTracker": "scanner",
    "CSV_COLUMNS": "writers", "CSV_HEADER": "writers", "RecordFile": "writers", "StateRows": "writers",
    "check_output_path": "writers", "host_usec": "writers", "is_state": "writers", "tlog_record": "writers",
    "whole_lines": "writers",
    "Command": "uplink", "CommandQueue": "uplink", "encode_command": "uplink",
    "LogOptions": "link", "LogSummary": "link", "StatusLine": "link", "TelemetryLogger": "link", "open_port": "link",
    "replay_tlog": "replay",
    "keygen": "signing", "read_key": "signing", "key_id": "signing", "SignatureCheck": "signing",
    "CorruptingRelay": "lossy", "uplink_trial": "lossy",
    "plot_log": "plot", "read_log_csv": "plot",
}
__all__ = sorted(_HOME)


def __getattr__(name: str):
    mod = _HOME.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)
