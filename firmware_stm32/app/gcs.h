/*
 * gcs.h - what a ground station (QGroundControl, MAVProxy, pymavlink) expects of a vehicle: the
 * flight modes in ArduSub's numbering, HEARTBEAT, SYS_STATUS, VFR_HUD, AUTOPILOT_VERSION,
 * PROTOCOL_VERSION, PING, TIMESYNC, the command protocol (every COMMAND_LONG and COMMAND_INT
 * acknowledged), SET_MODE and the mission protocol's empty lists (docs/telemetry.md).
 */
#ifndef GCS_H
#define GCS_H

#include <stdint.h>

#include "app.h"

/* HEARTBEAT.custom_mode: ArduSub's numbers (what pymavlink's mode_mapping_sub, MAVProxy and
 * QGroundControl decode for MAV_TYPE_SUBMARINE with MAV_AUTOPILOT_ARDUPILOTMEGA) */
#define GCS_MODE_ALT_HOLD 2u   /* depth hold: the controller runs (app_t.depth_hold) */
#define GCS_MODE_AUTO 3u       /* reserved: the thruster-calibration procedure (calib.c) when it runs */
#define GCS_MODE_SURFACE 9u    /* the failsafe: thruster neutral (APP_MODE_FAULT) */
#define GCS_MODE_MANUAL 19u    /* thruster neutral, no depth control (no pilot input on this vehicle) */

/* The flight mode the HEARTBEAT reports, from the application's state: the one place that decides. */
uint32_t gcs_custom_mode(const app_t *app);

/* Select a mode (SET_MODE, MAV_CMD_DO_SET_MODE): a MAV_RESULT (ACCEPTED; DENIED for SURFACE, which
 * only the failsafe enters; UNSUPPORTED for ArduSub modes this firmware does not have). */
uint8_t gcs_set_mode(app_t *app, uint32_t custom_mode);

/* 1 when the thruster is held at neutral (disarmed, MANUAL, arming or failsafe): a flash erase, which
 * stalls the core, may run then. */
int gcs_thruster_idle(const app_t *app);

#endif /* GCS_H */
