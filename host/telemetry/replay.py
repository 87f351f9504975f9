"""A .tlog back into the logger's CSV, read through pymavlink.mavutil."""
from __future__ import annotations

import os
import time
from pathlib import Path

from .errors import TelemetryError, one_line
from .link import LogSummary
from .protocol import VEHICLE_SYSID
from .scanner import SeqTracker
from .writers import CSV_HEADER, RecordFile, StateRows, check_output_path, same_file


def replay_tlog(tlog: Path, out: Path, sysid: int = VEHICLE_SYSID, cal_out: Path | None = None) -> LogSummary:
    """A .tlog (MAVProxy format) back into the CSV, read with pymavlink.mavutil.mavlink_connection.

    The output appears only when the replay succeeded (written to a temporary name, then renamed)."""
    tlog, out = Path(tlog), Path(out)
    if not tlog.is_file():
        raise TelemetryError(f"--replay {tlog}: no such file; give a .tlog written by abcdepth log --tlog or MAVProxy")
    if tlog.stat().st_size == 0:
        raise TelemetryError(f"--replay {tlog}: empty file; give a .tlog with recorded frames")
    check_output_path(out, "--out")
    if same_file(tlog, out):
        raise TelemetryError(f"--out {out}: same file as --replay; give the CSV another name")
    from pymavlink import mavutil

    t0 = time.monotonic()
    summary = LogSummary(source=str(tlog), out=str(out))
    rows, seq, stats = StateRows(sysid), SeqTracker(), summary.stats
    cal = None
    if cal_out is not None:
        from .calrec import CalRecord

        check_output_path(Path(cal_out), "--cal-out")
        cal = CalRecord(sysid)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    conn, f = None, None
    try:
        try:
            conn = mavutil.mavlink_connection(str(tlog.resolve()))  # absolute: no 'tcp:'-style prefix
        except Exception as exc:  # noqa: BLE001 - mavutil raises anything on a foreign file
            raise TelemetryError(f"--replay {tlog}: cannot read it as a .tlog ({one_line(exc)})") from None
        if not isinstance(conn, mavutil.mavlogfile):
            raise TelemetryError(f"--replay {tlog}: mavutil reads this name as a {type(conn).__name__}, not a "
                                 "telemetry log; give the capture a .tlog name")
        f = RecordFile(tmp, "--out", CSV_HEADER)
        while True:
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # noqa: BLE001
                raise TelemetryError(f"--replay {tlog}: garbled after {stats.frames} frames ({one_line(exc)}); "
                                     "is it a .tlog (8-byte timestamp + MAVLink frame records)?") from None
            if msg is None:
                break
            t = msg.get_type()
            if t == "BAD_DATA" or msg.get_msgId() < 0:
                summary.bad_records += 1
                continue
            stats.frames += 1
            stats.per_type[t] = stats.per_type.get(t, 0) + 1
            seq.update(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())
            if cal is not None:
                cal.update(msg)
            line = rows.update(msg, int(round(msg._timestamp * 1e6)))
            if line is not None:
                f.write(line.encode())
                summary.rows += 1
        stats.lost = seq.lost
        if stats.frames == 0:
            raise TelemetryError(f"--replay {tlog}: no MAVLink frame in it; is it a .tlog "
                                 "(8-byte big-endian µs timestamp + frame records)?")
        if summary.rows == 0:
            raise TelemetryError(f"--replay {tlog}: {stats.frames} frames but no ABCSTATE state "
                                 "(DEBUG_FLOAT_ARRAY name ABCSTATE); is it a log of this vehicle?")
        f.close()
        f = None
        os.replace(tmp, out)
        if cal is not None:
            from .calrec import write_record_csv

            summary.cal_samples, summary.cal_lost = cal.n, cal.lost
            if cal.n:
                write_record_csv(cal, cal_out)
    finally:
        if f is not None:
            f.close()
        tmp.unlink(missing_ok=True)
        if conn is not None:
            try:
                conn.close()
            except Exception:  # noqa: BLE001
                pass
    summary.duration_s = time.monotonic() - t0
    return summary
