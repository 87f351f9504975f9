"""What the logger and the vehicle agree on: ids, the ABCSTATE layout, the uplink's message ids,
MAVLink framing.  The ABCSTATE layout's home is codegen/telemetry.py (the firmware is generated
from it); it is read from there, not copied."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from codegen.calibration import COMMAND as _CAL_COMMAND
from codegen.telemetry import ABCSTATE_ARRAY_ID, ABCSTATE_FIELDS, ABCSTATE_NAME

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
LOGGER_SYSID, LOGGER_COMPID = 255, 190
STATE_NAME, STATE_ARRAY_ID = ABCSTATE_NAME, ABCSTATE_ARRAY_ID

# DEBUG_FLOAT_ARRAY "ABCSTATE" data[] layout (index -> meaning), as the firmware sends it.
STATE_FIELDS = ABCSTATE_FIELDS
MODE_NAMES = {0: "arming", 1: "control", 2: "fault"}

# SET_POSITION_TARGET_LOCAL_NED: ignore everything but z (no FORCE_SET bit).
SETPOINT_TYPE_MASK = sum(getattr(mavlink2, f"POSITION_TARGET_TYPEMASK_{n}_IGNORE")
                         for n in ("X", "Y", "VX", "VY", "VZ", "AX", "AY", "AZ", "YAW", "YAW_RATE"))
MSG_ID_SETPOINT = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED   # 84; COMMAND_ACK.command for it
CMD_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM                    # 400
CMD_CALIBRATION = mavlink2.MAV_CMD_USER_1     # 31010: the calibration, param1 1 start / 0 abort (codegen/calibration.py)

MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
V2_OVERHEAD, V1_OVERHEAD, SIGNATURE_LEN = 12, 8, 13
KNOWN_IDS = frozenset(mavlink2.mavlink_map)

assert CMD_CALIBRATION == _CAL_COMMAND
