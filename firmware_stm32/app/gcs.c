/*
 * gcs.c - ground-station services (gcs.h): modes, HEARTBEAT, SYS_STATUS, VFR_HUD, commands
 * (COMMAND_LONG, COMMAND_INT), SET_MODE, AUTOPILOT_VERSION, PROTOCOL_VERSION, PING, TIMESYNC and
 * the empty mission lists. No registers: abc_hal.h only.
 */
#include "gcs.h"

#include <string.h>

#include "abc_hal.h"
#include "gcs_link.h"

/* PROTOCOL_VERSION (300) is not in the common.xml of pymavlink 2.4.x (the C library has no packer for
 * it): packed here from the MAVLink definition (common.xml of mavlink/mavlink: version, min_version,
 * max_version uint16_t, spec_version_hash, library_version_hash uint8_t[8]); CRC_EXTRA computed from
 * that definition by the MAVLink rule (tests/telemetry/test_gcs.py checks it with pymavlink's x25crc). */
#define GCS_MSG_ID_PROTOCOL_VERSION 300u
#define GCS_PROTOCOL_VERSION_LEN 22u
#define GCS_PROTOCOL_VERSION_CRC_EXTRA 217u

/* the capabilities AUTOPILOT_VERSION claims: only what this firmware does */
#define GCS_CAPABILITIES ((uint64_t)(MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | MAV_PROTOCOL_CAPABILITY_COMMAND_INT | \
                                     MAV_PROTOCOL_CAPABILITY_MAVLINK2))

/* the last COMMAND_LONG acted on, to answer its retries without acting again */
static struct {
    uint8_t valid, sysid, compid, result, target;
    uint16_t command;
    float param[7];
} g_last_cmd;

void gcs_init(void)
{
    memset(&g_last_cmd, 0, sizeof(g_last_cmd));
}

uint32_t gcs_custom_mode(const app_t *app)
{
    if (calib_active(&app->cal)) {
        return GCS_MODE_AUTO;      /* the thruster calibration (calib.h): an automatic procedure */
    }
    if (app->mode == APP_MODE_FAULT) {
        return GCS_MODE_SURFACE;
    }
    return app->depth_hold ? GCS_MODE_ALT_HOLD : GCS_MODE_MANUAL;
}

uint8_t gcs_set_mode(app_t *app, uint32_t custom_mode)
{
    switch (custom_mode) {
    case GCS_MODE_ALT_HOLD:
        app->depth_hold = true;   /* the filters restart at the measurement at the next control step */
        return MAV_RESULT_ACCEPTED;
    case GCS_MODE_MANUAL:
        app->depth_hold = false;
        calib_request_abort(&app->cal);   /* leaving depth hold ends a calibration (neutral) */
        return MAV_RESULT_ACCEPTED;
    case GCS_MODE_SURFACE:
        return MAV_RESULT_DENIED;  /* the failsafe's: entered on a sensor fault, left when it clears */
    default:
        return MAV_RESULT_UNSUPPORTED;  /* AUTO: entered only by the calibration's own command */
    }
}

int gcs_thruster_idle(const app_t *app)
{
    return !(app->armed && app->depth_hold && app->mode == APP_MODE_CONTROL);
}

static uint8_t system_status(telem_t *t, const app_t *app)
{
    uint32_t new_faults = app->fault_flags & ~t->hb_faults;
    t->hb_faults = app->fault_flags;
    if (app->mode == APP_MODE_FAULT || new_faults != 0u) {  /* in failsafe, or a fault since the last one */
        return MAV_STATE_CRITICAL;
    }
    if (app->mode == APP_MODE_ARMING) {
        return MAV_STATE_BOOT;
    }
    return app->armed ? MAV_STATE_ACTIVE : MAV_STATE_STANDBY;
}

void gcs_send_heartbeat(telem_t *t, const app_t *app)
{
    mavlink_message_t *msg = telem_tx();
    uint8_t base = (uint8_t)(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (app->armed ? MAV_MODE_FLAG_SAFETY_ARMED : 0));
    mavlink_msg_heartbeat_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), msg, MAV_TYPE_SUBMARINE,
                                    MAV_AUTOPILOT_ARDUPILOTMEGA, base, gcs_custom_mode(app), system_status(t, app));
    telem_send(t, msg);
}

static uint16_t sat16(uint32_t v)
{
    return v > 0xFFFFu ? (uint16_t)0xFFFFu : (uint16_t)v;
}

void gcs_send_sys_status(telem_t *t, const app_t *app, uint32_t now)
{
    mavlink_message_t *msg = telem_tx();
    abc_hal_status_t hs;
    const uint32_t sensor = MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, motors = MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
                   zctl = MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL;
    const uint32_t sensor_faults = APP_FAULT_SENSOR_BUS | APP_FAULT_SENSOR_CRC | APP_FAULT_SENSOR_READING |
                                   APP_FAULT_DEPTH_RANGE | APP_FAULT_SAMPLE_TIMEOUT | APP_FAULT_SENSOR_GATE |
                                   APP_FAULT_PROM_ZERO | APP_FAULT_PROM_REPEATED | APP_FAULT_PROM_PRODUCT;
    uint32_t enabled = sensor, health = 0u, window = now - t->t_load_us;
    uint16_t load = 0u;
    abc_hal_status(&hs);
    if (app->armed) {
        enabled |= motors;
    }
    if (!gcs_thruster_idle(app)) {
        enabled |= zctl;
    }
    if (app->sensor.healthy && app->mode != APP_MODE_FAULT && (app->fault_now & sensor_faults) == 0u) {
        health |= sensor;
    }
    if ((hs.flags & ABC_HAL_FLAG_INIT_ERROR) == 0u) {
        health |= motors;
    }
    if (app->mode != APP_MODE_FAULT) {
        health |= zctl;
    }
    /* no geofence, so none breached: the bit set in health only (not present), as ArduPilot does, so that a
     * ground station (MAVProxy's fence module) does not report a breach */
    health |= MAV_SYS_STATUS_GEOFENCE;
    if (window > 0u) {   /* the share of the time the superloop was busy (not asleep in abc_hal_idle) */
        uint64_t l = (uint64_t)t->busy_us * 1000u / window;
        load = (uint16_t)(l > 1000u ? 1000u : l);
    }
    t->busy_us = 0u;
    t->t_load_us = now;
    mavlink_msg_sys_status_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), msg, sensor | motors | zctl, enabled,
                                     health, load, UINT16_MAX, -1, -1, 0u, sat16(hs.uart_rx_dropped),
                                     sat16(hs.bus_errors), sat16(app->gate.rejected), sat16(hs.watchdog_resets),
                                     sat16(app->bus_failed_periods), 0u, 0u, 0u);
    telem_send(t, msg);
}

void gcs_send_vfr_hud(telem_t *t, const app_t *app)
{
    mavlink_message_t *msg = telem_tx();
    int32_t u = (int32_t)app->pwm_us - (int32_t)APP_PWM_NEUTRAL_US;
    int32_t span = u >= 0 ? (int32_t)APP_PWM_MAX_US - (int32_t)APP_PWM_NEUTRAL_US
                          : (int32_t)APP_PWM_NEUTRAL_US - (int32_t)APP_PWM_MIN_US;
    uint16_t throttle = 0u;
    if (span > 0) {   /* % of the thruster's travel from neutral, either way */
        int32_t a = u >= 0 ? u : -u;
        throttle = (uint16_t)((a * 100 + span / 2) / span);
    }
    mavlink_msg_vfr_hud_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), msg, 0.0f, 0.0f, 0, throttle,
                                  -(float)app->depth_um * 1e-6f, -(float)app->gate.v_um_s * 1e-6f);
    telem_send(t, msg);
}

static __attribute__((noinline)) void send_autopilot_version(telem_t *t)
{
    mavlink_message_t *msg = telem_tx();
    static const uint8_t zero8[8] = {0};
    uint8_t uid[12], uid2[18];
    uint64_t uid64 = 0u;
    uint32_t i;
    abc_hal_unique_id(uid);
    memset(uid2, 0, sizeof(uid2));
    memcpy(uid2, uid, sizeof(uid));
    for (i = 0u; i < 8u; ++i) {
        uid64 |= (uint64_t)uid[i] << (8u * i);
    }
    mavlink_msg_autopilot_version_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), msg, GCS_CAPABILITIES,
                                            APP_FW_VERSION | FIRMWARE_VERSION_TYPE_DEV, 0u, 0u, 0u, zero8, zero8,
                                            zero8, 0u, 0u, uid64, uid2);
    telem_send(t, msg);
}

static __attribute__((noinline)) void send_protocol_version(telem_t *t)
{
    mavlink_message_t *msg = telem_tx();
    uint8_t *p = (uint8_t *)_MAV_PAYLOAD_NON_CONST(msg);
    memset(p, 0, GCS_PROTOCOL_VERSION_LEN);
    p[0] = 200u; p[1] = 0u;   /* version 2.0 (x100) */
    p[2] = 200u; p[3] = 0u;   /* min_version: MAVLink 1 commands are refused (the uplink policy) */
    p[4] = 200u; p[5] = 0u;   /* max_version; spec and library hashes left 0 (not known to the build) */
    msg->msgid = GCS_MSG_ID_PROTOCOL_VERSION;
    mavlink_finalize_message_buffer(msg, APP_MAV_SYSID, TELEM_COMPID, telem_status(), GCS_PROTOCOL_VERSION_LEN,
                                  GCS_PROTOCOL_VERSION_LEN, GCS_PROTOCOL_VERSION_CRC_EXTRA);
    telem_send(t, msg);
}

/* a message by id for MAV_CMD_REQUEST_MESSAGE (ids of messages sent, not parsed); 0 when it is not one
 * this vehicle sends */
static int send_message(telem_t *t, const app_t *app, uint32_t id)
{
    if (id == MAVLINK_MSG_ID_AUTOPILOT_VERSION) {
        send_autopilot_version(t);
    } else if (id == GCS_MSG_ID_PROTOCOL_VERSION) {
        send_protocol_version(t);
    } else if (id == MAVLINK_MSG_ID_HEARTBEAT) {
        gcs_send_heartbeat(t, app);
    } else if (id == MAVLINK_MSG_ID_SYS_STATUS) {
        gcs_send_sys_status(t, app, abc_hal_micros());
    } else if (id == MAVLINK_MSG_ID_VFR_HUD) {
        gcs_send_vfr_hud(t, app);
    } else {
        return 0;
    }
    return 1;
}

/* A command's result, acting on it; *after: a message to send after the ack (0: none) */
static uint8_t command(app_t *app, uint16_t cmd, const float *p, uint32_t *after)
{
    *after = 0xFFFFFFFFu;
    switch (cmd) {
    case MAV_CMD_COMPONENT_ARM_DISARM:
        if (p[0] == 1.0f || p[0] == 0.0f) {
            app->armed = p[0] == 1.0f;
            return MAV_RESULT_ACCEPTED;
        }
        return MAV_RESULT_DENIED;
    case CAL_MAV_CMD:
        /* ---- calibration (calib.h): param1 1 start, 0 abort; a refusal's reason follows as STATUSTEXT ---- */
        if (p[0] == 0.0f) {
            calib_request_abort(&app->cal);
            return MAV_RESULT_ACCEPTED;
        }
        if (p[0] != 1.0f) {
            return MAV_RESULT_DENIED;
        }
        return calib_request_start(&app->cal, app->armed, app->mode == APP_MODE_CONTROL && app->depth_hold,
                                   app->depth_um, abc_hal_micros()) == CALIB_START_OK ? MAV_RESULT_ACCEPTED
                                                                                     : MAV_RESULT_DENIED;
    case MAV_CMD_DO_SET_MODE:
        /* range checks first: a float out of range (or NaN) must not reach an integer conversion */
        if (!(p[0] >= 0.0f && p[0] < 256.0f) || ((uint32_t)p[0] & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) == 0u ||
            !(p[1] >= 0.0f && p[1] < 256.0f)) {
            return MAV_RESULT_UNSUPPORTED;   /* only custom modes (ArduSub's numbers) */
        }
        return gcs_set_mode(app, (uint32_t)p[1]);
    case MAV_CMD_REQUEST_MESSAGE:
        if (!(p[0] >= 0.0f && p[0] < 16777216.0f)) {
            return MAV_RESULT_DENIED;
        }
        *after = (uint32_t)p[0];
        return (*after == MAVLINK_MSG_ID_AUTOPILOT_VERSION || *after == GCS_MSG_ID_PROTOCOL_VERSION ||
                *after == MAVLINK_MSG_ID_HEARTBEAT || *after == MAVLINK_MSG_ID_SYS_STATUS ||
                *after == MAVLINK_MSG_ID_VFR_HUD) ? MAV_RESULT_ACCEPTED : MAV_RESULT_UNSUPPORTED;
    case MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        if (p[0] != 1.0f) {
            return MAV_RESULT_DENIED;
        }
        *after = MAVLINK_MSG_ID_AUTOPILOT_VERSION;
        return MAV_RESULT_ACCEPTED;
    case MAV_CMD_REQUEST_PROTOCOL_VERSION:
        *after = GCS_MSG_ID_PROTOCOL_VERSION;
        return MAV_RESULT_ACCEPTED;
    default:
        return MAV_RESULT_UNSUPPORTED;
    }
}

static int same_floats(const float *a, const float *b, uint32_t n)
{
    return memcmp(a, b, n * sizeof(float)) == 0;  /* bit for bit: a retry carries the same bytes */
}

/* a command that changes the vehicle's state: refused (DENIED) when broadcast (target system 0), so that a
 * command signed for one vehicle of a fleet is not taken by all of them (docs/telemetry.md, "Uplink policy") */
static int changes_state(uint16_t cmd)
{
    return cmd == MAV_CMD_COMPONENT_ARM_DISARM || cmd == CAL_MAV_CMD || cmd == MAV_CMD_DO_SET_MODE;
}

static uint8_t command_to(app_t *app, uint8_t target, uint16_t cmd, const float *p, uint32_t *after)
{
    if (target == 0u && changes_state(cmd)) {
        *after = 0xFFFFFFFFu;
        return MAV_RESULT_DENIED;
    }
    return command(app, cmd, p, after);
}

static int32_t arm_tag(uint16_t cmd, float p1)
{
    return ((cmd == MAV_CMD_COMPONENT_ARM_DISARM || cmd == CAL_MAV_CMD) && (p1 == 1.0f || p1 == 0.0f)) ?
           1 + (int32_t)p1 : 0;
}

static void finish(telem_t *t, app_t *app, const mavlink_message_t *msg, uint16_t cmd, uint8_t result, int32_t tag,
                   uint32_t after)
{
    if (result != MAV_RESULT_ACCEPTED) {
        t->rx_refused += 1u;
    }
    t->cmds_applied += 1u;
    telem_ack(t, cmd, result, tag, msg->sysid, msg->compid);
    if (result == MAV_RESULT_ACCEPTED && after != 0xFFFFFFFFu) {
        (void)send_message(t, app, after);
    }
}

static __attribute__((noinline)) void handle_command_long(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_command_long_t c;
    float param[7];
    uint8_t result;
    uint32_t after;
    mavlink_msg_command_long_decode(msg, &c);
    if (!telem_for_us(c.target_system, c.target_component)) {
        return;
    }
    param[0] = c.param1; param[1] = c.param2; param[2] = c.param3; param[3] = c.param4;
    param[4] = c.param5; param[5] = c.param6; param[6] = c.param7;
    /* a retransmission (confirmation > 0) of the command acted on last: the same answer, no action */
    if (c.confirmation > 0u && g_last_cmd.valid && g_last_cmd.sysid == msg->sysid && g_last_cmd.compid == msg->compid &&
        g_last_cmd.command == c.command && g_last_cmd.target == c.target_system &&
        same_floats(g_last_cmd.param, param, 7u)) {
        t->rx_duplicates += 1u;
        telem_ack(t, c.command, g_last_cmd.result, arm_tag(c.command, c.param1), msg->sysid, msg->compid);
        return;
    }
    result = command_to(app, c.target_system, c.command, param, &after);
    g_last_cmd.valid = 1u;
    g_last_cmd.sysid = msg->sysid;
    g_last_cmd.compid = msg->compid;
    g_last_cmd.command = c.command;
    g_last_cmd.target = c.target_system;
    g_last_cmd.result = result;
    memcpy(g_last_cmd.param, param, sizeof(param));
    finish(t, app, msg, c.command, result, arm_tag(c.command, c.param1), after);
}

static __attribute__((noinline)) void handle_command_int(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_command_int_t c;
    float param[7];
    uint8_t result;
    uint32_t after;
    mavlink_msg_command_int_decode(msg, &c);
    if (!telem_for_us(c.target_system, c.target_component)) {
        return;
    }
    param[0] = c.param1; param[1] = c.param2; param[2] = c.param3; param[3] = c.param4;
    param[4] = (float)c.x; param[5] = (float)c.y; param[6] = c.z;
    result = command_to(app, c.target_system, c.command, param, &after);
    /* acted on: the COMMAND_LONG remembered is no longer the last command, so that a late retry of it (a disarm,
     * say) is not answered ACCEPTED without acting after this one changed the state again */
    g_last_cmd.valid = 0u;
    finish(t, app, msg, c.command, result, arm_tag(c.command, c.param1), after);
}

static __attribute__((noinline)) void handle_set_mode(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_set_mode_t m;
    uint8_t result;
    mavlink_msg_set_mode_decode(msg, &m);
    if (m.target_system != APP_MAV_SYSID) {
        return;
    }
    result = (m.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) != 0u ? gcs_set_mode(app, m.custom_mode)
                                                                     : MAV_RESULT_UNSUPPORTED;
    g_last_cmd.valid = 0u;   /* as for COMMAND_INT: a later retry of the remembered COMMAND_LONG is acted on again */
    /* acknowledged as ArduPilot does: COMMAND_ACK with command = the message id of SET_MODE (11) */
    finish(t, app, msg, MAVLINK_MSG_ID_SET_MODE, result, 0, 0xFFFFFFFFu);
}

/* No MAVLink FTP here (MAV_PROTOCOL_CAPABILITY_FTP is not claimed), but MAVProxy tries it for the
 * parameters anyway: a NAK (ERR_UnknownCommand) to every request makes it fall back to PARAM_REQUEST_LIST
 * at once instead of after its time-outs. */
static __attribute__((noinline)) void handle_ftp(telem_t *t, const mavlink_message_t *msg)
{
    /* wire order: target_network, target_system, target_component, payload[251] (seq u16, session, opcode,
     * size, req_opcode, burst_complete, padding, offset u32, data); read in place, trimmed bytes are 0 */
    const uint8_t *in = (const uint8_t *)_MAV_PAYLOAD(msg);
    mavlink_message_t *out = telem_tx();
    uint8_t *o = (uint8_t *)_MAV_PAYLOAD_NON_CONST(out);
    uint8_t b[7];
    uint16_t seq;
    uint32_t k;
    for (k = 0u; k < sizeof(b); ++k) {
        b[k] = k < msg->len ? in[k] : 0u;
    }
    if (!(b[1] == APP_MAV_SYSID || b[1] == 0u) || b[6] == 128u || b[6] == 129u) {
        return;   /* not for us, or someone's answer */
    }
    seq = (uint16_t)((b[3] | (b[4] << 8)) + 1u);
    memset(o, 0, MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL_LEN);
    o[1] = msg->sysid;
    o[2] = msg->compid;
    o[3] = (uint8_t)seq;
    o[4] = (uint8_t)(seq >> 8);
    o[5] = b[5];          /* session */
    o[6] = 129u;          /* Nack */
    o[7] = 1u;            /* size: the error code */
    o[8] = b[6];          /* req_opcode */
    o[15] = 7u;           /* data[0]: ERR_UnknownCommand */
    out->msgid = MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL;
    mavlink_finalize_message_buffer(out, APP_MAV_SYSID, TELEM_COMPID, telem_status(),
                                    MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL_MIN_LEN, MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL_LEN,
                                    MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL_CRC);
    telem_send(t, out);
}

int gcs_handle(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_message_t *out = telem_tx();
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_COMMAND_LONG:
        handle_command_long(t, app, msg);
        return 1;
    case MAVLINK_MSG_ID_COMMAND_INT:
        handle_command_int(t, app, msg);
        return 1;
    case MAVLINK_MSG_ID_SET_MODE:
        handle_set_mode(t, app, msg);
        return 1;
    case MAVLINK_MSG_ID_MISSION_REQUEST_LIST: {
        mavlink_mission_request_list_t r;
        mavlink_msg_mission_request_list_decode(msg, &r);
        if (telem_for_us(r.target_system, r.target_component)) {
            /* no missions, fences or rally points: an empty list of the type asked for */
            mavlink_msg_mission_count_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), out, msg->sysid,
                                                msg->compid, 0u, r.mission_type);
            telem_send(t, out);
        }
        return 1;
    }
    case MAVLINK_MSG_ID_PING: {
        mavlink_ping_t p;
        mavlink_msg_ping_decode(msg, &p);
        if (p.target_system == 0u && p.target_component == 0u) {  /* a request, not someone's answer */
            mavlink_msg_ping_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), out, p.time_usec, p.seq,
                                       msg->sysid, msg->compid);
            telem_send(t, out);
        }
        return 1;
    }
    case MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
        handle_ftp(t, msg);
        return 1;
    case MAVLINK_MSG_ID_TIMESYNC: {
        mavlink_timesync_t s;
        mavlink_msg_timesync_decode(msg, &s);
        if (s.tc1 == 0) {   /* a request: our time (ns since boot) and theirs back */
            mavlink_msg_timesync_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), out,
                                           (int64_t)abc_hal_micros() * 1000, s.ts1);
            telem_send(t, out);
        }
        return 1;
    }
    default:
        return 0;
    }
}
