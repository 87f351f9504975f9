/*
 * abc_mavlink.c - the one definition of the MAVLink C library's helpers (abc_mavlink.h declares them:
 * MAVLINK_SEPARATE_HELPERS), so the application carries them once.
 */
#include "abc_mavlink.h"

#include "mavlink_helpers.h"
