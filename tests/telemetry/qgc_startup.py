"""QGroundControl's start-up requests in its order, with pymavlink, against a vehicle on PORT; prints the
vehicle's time (s since its boot, from the telemetry) at which each step completed, as JSON; exits 1 with
the step that timed out.

    MAVLINK20=1 python qgc_startup.py PORT N_PARAMS [KEY_HEX]

Run by tests/telemetry/test_ground_stations.py (in its own process: pymavlink picks its dialect at import)."""
import json
import sys
import time

from pymavlink import mavutil

def qgc_startup(port, n, key=None, timeout=30.0):
    """QGroundControl's start-up in its order; returns {step: the vehicle's time in s}; raises on a timeout
    (the timeouts are generous wall times; what a test compares is the vehicle's own clock)."""
    m = mavutil.mavlink_connection(port, source_system=255, source_component=190)
    assert m.mavlink20(), "run with MAVLINK20=1 (QGroundControl speaks MAVLink 2)"
    if key is not None:
        m.setup_signing(key, sign_outgoing=True)
    t = {}

    def vehicle_s():
        """The vehicle's clock now: the time stamp of its next ABCSTATE or SCALED_PRESSURE (call it only
        between steps: other messages meanwhile are not kept)."""
        msg = wait(["DEBUG_FLOAT_ARRAY", "SCALED_PRESSURE"], what="the vehicle's telemetry")
        return msg.time_usec * 1e-6 if msg.get_type() == "DEBUG_FLOAT_ARRAY" else msg.time_boot_ms * 1e-3

    def wait(kind, cond=lambda x: True, what=None, limit=timeout):
        end = time.monotonic() + limit
        while time.monotonic() < end:
            msg = m.recv_match(type=kind, blocking=True, timeout=0.2)
            if msg is not None and cond(msg):
                return msg
            m.mav.heartbeat_send(6, 8, 0, 0, 0)   # QGC's 1 Hz heartbeat (more often here: cheap)
        raise AssertionError(f"timeout waiting for {what or kind}")

    hb = wait("HEARTBEAT", lambda h: h.get_srcSystem() == 1, limit=120)   # the vehicle's first build compiles
    assert hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ack = wait("COMMAND_ACK", lambda a: a.command == 512, "ack of REQUEST_MESSAGE(AUTOPILOT_VERSION)")
    assert ack.result == 0
    v = wait("AUTOPILOT_VERSION")
    assert v.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    t["autopilot_version"] = vehicle_s()
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0)
    ack = wait("COMMAND_ACK", lambda a: a.command == 512, "ack of REQUEST_MESSAGE(PROTOCOL_VERSION)")
    assert ack.result == 0
    t["protocol_version"] = vehicle_s()
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 395, 0, 0, 0, 0, 0, 0)  # COMPONENT_INFORMATION
    ack = wait("COMMAND_ACK", lambda a: a.command == 512, "ack of REQUEST_MESSAGE(COMPONENT_INFORMATION)")
    assert ack.result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    m.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + 60.0                  # generous: a loaded machine runs the vehicle slower
    while len(got) < n and time.monotonic() < end:
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None:
            got[p.param_index] = p
    assert sorted(got) == list(range(n)), f"parameters: got {sorted(got)} of {n}"
    t["params"] = vehicle_s()
    for mt in (0, 1, 2):   # missions, fences, rally points
        m.mav.mission_request_list_send(1, 1, mt)
        c = wait("MISSION_COUNT", lambda c, mt=mt: c.mission_type == mt, f"MISSION_COUNT type {mt}")
        assert c.count == 0
        m.mav.mission_ack_send(1, 1, 0, mt)
    t["missions"] = vehicle_s()
    # the modes by name, as mavutil decodes them
    seen = set()
    for mode in ("MANUAL", "ALT_HOLD"):
        m.set_mode(mode)
        ack = wait("COMMAND_ACK", lambda a: a.command == 176, f"ack of mode {mode}")
        assert ack.result == 0
        wait("HEARTBEAT", lambda h: h.get_srcSystem() == 1 and mavutil.mode_string_v10(h) == mode, f"heartbeat in {mode}")
        m.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        seen.add(m.flightmode)
    assert seen == {"MANUAL", "ALT_HOLD"}
    m.close()
    return t




if __name__ == "__main__":
    key = bytes.fromhex(sys.argv[3]) if len(sys.argv) > 3 else None
    try:
        print(json.dumps(qgc_startup(sys.argv[1], int(sys.argv[2]), key)))
    except AssertionError as exc:
        print(f"qgc_startup: {exc}", file=sys.stderr)
        sys.exit(1)
