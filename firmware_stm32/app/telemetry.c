/*
 * telemetry.c - MAVLink 2 telemetry and uplink. No registers: abc_hal.h only.
 *
 * Signing (ABC_SIGNING, key from the generated abc_signing_key.h in the build directory) uses the
 * MAVLink C library's own implementation: mavlink_signing_t on channel 0 signs every frame packed
 * for it and checks every frame parsed on it (SHA-256 from the library's mavlink_sha256.h).
 * The signing clock (10 us units since 2015-01-01) starts at 0 at boot, advances with
 * abc_hal_micros() and jumps to any newer timestamp of an accepted frame (the library does that):
 * the newest accepted timestamp plus the time since, as the standard asks of a system without
 * a real-time clock. The ground station's signed heartbeats set it within a second of boot.
 */
#include "telemetry.h"

#include <string.h>

#include "abc_hal.h"
#include "abc_mavlink.h"

#ifdef ABC_SIGNING
#include "abc_signing_key.h"
static const uint8_t k_signing_key[32] = ABC_SIGNING_KEY_BYTES;
#endif

#define TELEM_COMPID 1u
#define TELEM_HB_PERIOD_US 1000000u
#define TELEM_TEXT_MIN_US 1000000u  /* at most one STATUSTEXT per second */
#define TELEM_COUNTS_PERIOD_US 10000000u  /* the robustness counters' STATUSTEXT: at most every 10 s */
#define ACK_SETPOINT_CMD 84u         /* COMMAND_ACK.command for a set-point: the message id */
#define SIGN_TICK_US 10u             /* the signing timestamp's unit */
/* A frame arrives as one burst; a partial frame followed by a silence this long was cut short (the
 * radio lost its end): drop it, or it would take the start of the next frame (a resend) with it. */
#define RX_GAP_US 100000u

static const uint8_t k_gcs_sysids[APP_GCS_SYSID_N] = APP_GCS_SYSIDS;
static mavlink_signing_t g_signing;          /* used only with a key */
static mavlink_signing_streams_t g_streams;
static telem_t *g_telem_last;                /* for telem_count() */

/* the last command of each kind acted on, to answer its retries without acting again */
static struct {
    uint8_t valid, sysid, compid, result;
    uint16_t command;
    float param[7];
} g_last_cmd;
static struct {
    uint8_t valid, sysid, compid, result, frame;
    uint16_t type_mask;
    uint32_t time_boot_ms;
    float z;
} g_last_sp;

static void send(telem_t *t, const mavlink_message_t *msg)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t len = mavlink_msg_to_send_buffer(buf, msg);
    size_t n = abc_hal_uart_write(buf, len);
    t->frames_sent += 1u;
    t->bytes_dropped += (uint32_t)(len - n);
}

void telem_state_values(const app_t *app, float out[TELEM_STATE_N])
{
    const abc_state_t *c = &app->ctl;
    /* the depth and set-point of the controller's last step (the latest sample before it runs) */
    int32_t depth = c->started ? c->zm : app->depth_um;
    int32_t setpoint = c->started ? c->zd : app->setpoint_um;
    out[TELEM_IX_DEPTH_M] = (float)depth * 1e-6f;
    out[TELEM_IX_SETPOINT_M] = (float)setpoint * 1e-6f;
    out[TELEM_IX_ERROR_M] = (float)(depth - setpoint) * 1e-6f;
    out[TELEM_IX_U_US] = (float)((int32_t)app->pwm_us - (int32_t)ABC_PWM_NEUTRAL);
    out[TELEM_IX_FAULT_FLAGS] = (float)app->fault_flags;
    out[TELEM_IX_SAT_EVENTS] = (float)c->sat_events;
    out[TELEM_IX_MODE] = (float)app->mode;
    out[TELEM_IX_PWM_US] = (float)app->pwm_us;
    out[TELEM_IX_ARMED] = app->armed ? 1.0f : 0.0f;
    abc_telemetry_fill(c, out);  /* the law's own values (abc_law.h, generated per law) */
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

static void send_heartbeat(telem_t *t, const app_t *app)
{
    mavlink_message_t msg;
    uint8_t base = (uint8_t)(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (app->armed ? MAV_MODE_FLAG_SAFETY_ARMED : 0));
    mavlink_msg_heartbeat_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &msg, MAV_TYPE_SUBMARINE,
                                    MAV_AUTOPILOT_GENERIC, base, (uint32_t)app->mode, system_status(t, app));
    send(t, &msg);
}

/* Append the NUL-terminated string a to the NUL-terminated string s (size n), truncating. */
static void append_str(char *s, size_t n, const char *a)
{
    size_t len = 0u;
    while (len < n && s[len] != '\0') {
        len++;
    }
    while (*a != '\0' && len + 1u < n) {
        s[len++] = *a++;
    }
    if (len < n) {
        s[len] = '\0';
    }
}

/* Append the decimal digits of v to the NUL-terminated string s (size n), truncating. */
static void append_u32(char *s, size_t n, uint32_t v)
{
    char digits[10];
    size_t k = 0u, len = 0u;
    do {
        digits[k++] = (char)('0' + (int)(v % 10u));
        v /= 10u;
    } while (v != 0u && k < sizeof(digits));
    while (len < n && s[len] != '\0') {
        len++;
    }
    while (k > 0u && len + 1u < n) {
        s[len++] = digits[--k];
    }
    if (len < n) {
        s[len] = '\0';
    }
}

static void send_text(telem_t *t, uint8_t severity, const char *text)
{
    mavlink_message_t msg;
    char buf[50];
    size_t i;
    for (i = 0u; i < sizeof(buf); ++i) {
        buf[i] = '\0';
    }
    for (i = 0u; i < sizeof(buf) && text[i] != '\0'; ++i) {
        buf[i] = text[i];
    }
    mavlink_msg_statustext_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &msg, severity, buf, 0u, 0u);
    send(t, &msg);
}

/* tag (COMMAND_ACK.result_param2): which command of its kind the ack answers, so that a late ack of
 * a retried command does not settle the next one: a set-point's time_boot_ms, 1 + param1 for an
 * arm/disarm, 0 otherwise (docs/telemetry.md, "Reliability") */
static void send_ack(telem_t *t, uint16_t command, uint8_t result, int32_t tag, uint8_t to_sys, uint8_t to_comp)
{
    mavlink_message_t msg;
    mavlink_msg_command_ack_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &msg, command, result, 0u, tag,
                                      to_sys, to_comp);
    send(t, &msg);
    t->acks_sent += 1u;
}

static int for_us(uint8_t sys, uint8_t comp)
{
    return (sys == APP_MAV_SYSID || sys == 0u) && (comp == TELEM_COMPID || comp == 0u);
}

static int from_gcs(uint8_t sysid)
{
    uint32_t i;
    for (i = 0u; i < (uint32_t)APP_GCS_SYSID_N; ++i) {
        if (k_gcs_sysids[i] == sysid) {
            return 1;
        }
    }
    return 0;
}

static int same_floats(const float *a, const float *b, uint32_t n)
{
    return memcmp(a, b, n * sizeof(float)) == 0;  /* bit for bit: a retry carries the same bytes */
}

static void handle_command_long(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_command_long_t c;
    float param[7];
    uint8_t result;
    int32_t tag;
    mavlink_msg_command_long_decode(msg, &c);
    if (!for_us(c.target_system, c.target_component)) {
        return;
    }
    param[0] = c.param1; param[1] = c.param2; param[2] = c.param3; param[3] = c.param4;
    param[4] = c.param5; param[5] = c.param6; param[6] = c.param7;
    tag = ((c.command == MAV_CMD_COMPONENT_ARM_DISARM || c.command == CAL_MAV_CMD) &&
           (c.param1 == 1.0f || c.param1 == 0.0f)) ? 1 + (int32_t)c.param1 : 0;
    /* a retransmission (confirmation > 0) of the command acted on last: the same answer, no action */
    if (c.confirmation > 0u && g_last_cmd.valid && g_last_cmd.sysid == msg->sysid && g_last_cmd.compid == msg->compid &&
        g_last_cmd.command == c.command && same_floats(g_last_cmd.param, param, 7u)) {
        t->rx_duplicates += 1u;
        send_ack(t, c.command, g_last_cmd.result, tag, msg->sysid, msg->compid);
        return;
    }
    if (c.command == MAV_CMD_COMPONENT_ARM_DISARM && (c.param1 == 1.0f || c.param1 == 0.0f)) {
        app->armed = c.param1 == 1.0f;
        result = MAV_RESULT_ACCEPTED;
    } else if (c.command == CAL_MAV_CMD && (c.param1 == 1.0f || c.param1 == 0.0f)) {
        /* ---- calibration (calib.h): param1 1 start, 0 abort; a refusal's reason follows as STATUSTEXT ---- */
        if (c.param1 == 0.0f) {
            calib_request_abort(&app->cal);
            result = MAV_RESULT_ACCEPTED;
        } else {
            result = calib_request_start(&app->cal, app->armed, app->mode == APP_MODE_CONTROL, app->depth_um,
                                         abc_hal_micros()) == CALIB_START_OK ? MAV_RESULT_ACCEPTED : MAV_RESULT_DENIED;
            if (result != MAV_RESULT_ACCEPTED) {
                t->rx_refused += 1u;   /* refused on its content, like a bad arm */
            }
        }
        /* ---- end calibration ---- */
    } else {
        t->rx_refused += 1u;
        result = (c.command == MAV_CMD_COMPONENT_ARM_DISARM || c.command == CAL_MAV_CMD) ? MAV_RESULT_DENIED :
                 MAV_RESULT_UNSUPPORTED;
    }
    t->cmds_applied += 1u;
    g_last_cmd.valid = 1u;
    g_last_cmd.sysid = msg->sysid;
    g_last_cmd.compid = msg->compid;
    g_last_cmd.command = c.command;
    g_last_cmd.result = result;
    memcpy(g_last_cmd.param, param, sizeof(param));
    send_ack(t, c.command, result, tag, msg->sysid, msg->compid);
}

static void handle_setpoint(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_set_position_target_local_ned_t p;
    float z_um;
    uint8_t result;
    mavlink_msg_set_position_target_local_ned_decode(msg, &p);
    if (!for_us(p.target_system, p.target_component)) {
        return;
    }
    /* a resend of the last set-point (the sender keeps time_boot_ms across its retries) */
    if (g_last_sp.valid && g_last_sp.sysid == msg->sysid && g_last_sp.compid == msg->compid &&
        g_last_sp.time_boot_ms == p.time_boot_ms && g_last_sp.frame == p.coordinate_frame &&
        g_last_sp.type_mask == p.type_mask && same_floats(&g_last_sp.z, &p.z, 1u)) {
        t->rx_duplicates += 1u;
        send_ack(t, ACK_SETPOINT_CMD, g_last_sp.result, (int32_t)p.time_boot_ms, msg->sysid, msg->compid);
        return;
    }
    z_um = p.z * 1e6f;
    /* z must be finite (NaN fails both comparisons) and inside the profile's limits */
    if (p.coordinate_frame == MAV_FRAME_LOCAL_NED && (p.type_mask & POSITION_TARGET_TYPEMASK_Z_IGNORE) == 0u &&
        z_um >= (float)APP_SETPOINT_MIN_UM && z_um <= (float)APP_SETPOINT_MAX_UM) {
        app_set_setpoint(app, (int32_t)(z_um + 0.5f));
        result = MAV_RESULT_ACCEPTED;
    } else {
        t->rx_refused += 1u;
        result = MAV_RESULT_DENIED;
    }
    t->cmds_applied += 1u;
    g_last_sp.valid = 1u;
    g_last_sp.sysid = msg->sysid;
    g_last_sp.compid = msg->compid;
    g_last_sp.time_boot_ms = p.time_boot_ms;
    g_last_sp.frame = p.coordinate_frame;
    g_last_sp.type_mask = p.type_mask;
    g_last_sp.z = p.z;
    g_last_sp.result = result;
    send_ack(t, ACK_SETPOINT_CMD, result, (int32_t)p.time_boot_ms, msg->sysid, msg->compid);
}

static int is_command(uint32_t msgid)
{
    return msgid == MAVLINK_MSG_ID_COMMAND_LONG || msgid == MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED;
}

/* The uplink policy: a command is acted on only if it passes every check, in this order (a refused
 * one is counted once, under the first check it fails, and not answered). */
static void handle(telem_t *t, app_t *app, const mavlink_message_t *msg, uint8_t framing)
{
    int signed_frame = msg->magic == MAVLINK_STX && (msg->incompat_flags & MAVLINK_IFLAG_SIGNED) != 0u;
    if (framing == MAVLINK_FRAMING_OK) {
        t->rx_frames += 1u;
    }
    /* ---- calibration (calib.h): the ground station's HEARTBEAT is its dead-man's switch; it counts
     * only as MAVLink 2 from a ground-station id, with a key only signed with it, without one unsigned ---- */
    if (msg->msgid == MAVLINK_MSG_ID_HEARTBEAT && framing == MAVLINK_FRAMING_OK && msg->magic == MAVLINK_STX &&
        from_gcs(msg->sysid)) {
#ifndef ABC_SIGNING
        if (!signed_frame)
#endif
        {
            calib_gcs_heartbeat(&app->cal, abc_hal_micros());
        }
    }
    /* ---- end calibration ---- */
    if (!is_command(msg->msgid)) {
        return;
    }
    if (msg->magic != MAVLINK_STX) {
        t->rx_mavlink1 += 1u;
        return;
    }
    if (framing != MAVLINK_FRAMING_OK) {  /* only with a key: the library refused its signature */
        if (!signed_frame) {
            t->rx_unsigned += 1u;
        } else if (g_signing.last_status == MAVLINK_SIGNING_STATUS_REPLAY) {
            t->rx_replayed += 1u;
        } else if (g_signing.last_status == MAVLINK_SIGNING_STATUS_BAD_SIGNATURE) {
            t->rx_bad_signature += 1u;
        } else {
            t->rx_stale += 1u;  /* OLD_TIMESTAMP, or no stream slot left for a new stream */
        }
        return;
    }
#ifndef ABC_SIGNING
    if (signed_frame) {  /* no key to check it with: a signature nobody can verify is no better than none */
        t->rx_signed_no_key += 1u;
        return;
    }
#endif
    if (!from_gcs(msg->sysid)) {
        t->rx_not_gcs += 1u;
        return;
    }
    if (msg->msgid == MAVLINK_MSG_ID_COMMAND_LONG) {
        handle_command_long(t, app, msg);
    } else {
        handle_setpoint(t, app, msg);
    }
}

/* ---- calibration (calib.h): its record frames as they fill, and its texts (start, refusal, end)
 * ahead of the others, within the one-per-second STATUSTEXT budget ---- */
static void calib_send(telem_t *t, app_t *app, uint32_t now)
{
    float data[58];
    char text[CALIB_TEXT_LEN];
    uint8_t severity;
    static const char name[10] = CAL_REC_NAME;
    if (calib_take_frame(&app->cal, data)) {
        mavlink_message_t m;
        mavlink_msg_debug_float_array_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &m, (uint64_t)now, name,
                                                (uint16_t)CAL_REC_ARRAY_ID, data);
        send(t, &m);
    }
    if (app->cal.text_pending && (int32_t)(now - t->t_next_text_us) >= 0 &&
        calib_take_text(&app->cal, text, &severity)) {
        send_text(t, severity, text);
        t->t_next_text_us = now + TELEM_TEXT_MIN_US;
    }
}
/* ---- end calibration ---- */

uint32_t telem_count(int what)
{
    const telem_t *t = g_telem_last;
    if (t == 0) {
        return 0u;
    }
    switch (what) {
    case TELEM_COUNT_RX_NOT_GCS: return t->rx_not_gcs;
    case TELEM_COUNT_RX_MAVLINK1: return t->rx_mavlink1;
    case TELEM_COUNT_RX_UNSIGNED: return t->rx_unsigned;
    case TELEM_COUNT_RX_BAD_SIGNATURE: return t->rx_bad_signature;
    case TELEM_COUNT_RX_REPLAYED: return t->rx_replayed;
    case TELEM_COUNT_RX_STALE: return t->rx_stale;
    case TELEM_COUNT_RX_SIGNED_NO_KEY: return t->rx_signed_no_key;
    case TELEM_COUNT_RX_DUPLICATES: return t->rx_duplicates;
    case TELEM_COUNT_CMDS_APPLIED: return t->cmds_applied;
#ifdef ABC_SIGNING
    case TELEM_COUNT_SIGNING: return 1u;
#endif
    case TELEM_COUNT_SIGN_TIMESTAMP_LO: return (uint32_t)(g_signing.timestamp & 0xFFFFFFFFu);
    case TELEM_COUNT_SIGN_TIMESTAMP_HI: return (uint32_t)(g_signing.timestamp >> 32);
    default: return 0u;
    }
}

void telem_init(telem_t *t)
{
    mavlink_status_t *st = mavlink_get_channel_status(MAVLINK_COMM_0);
    memset(t, 0, sizeof(*t));
    memset(st, 0, sizeof(*st));  /* a boot: the sequence restarts at 0, the parser is idle */
    memset(&g_last_cmd, 0, sizeof(g_last_cmd));
    memset(&g_last_sp, 0, sizeof(g_last_sp));
    memset(&g_signing, 0, sizeof(g_signing));
    memset(&g_streams, 0, sizeof(g_streams));
#ifdef ABC_SIGNING
    memcpy(g_signing.secret_key, k_signing_key, sizeof(g_signing.secret_key));
    g_signing.flags = MAVLINK_SIGNING_FLAG_SIGN_OUTGOING;
    g_signing.link_id = 0u;
    g_signing.timestamp = 0u;            /* no clock: the first accepted ground-station frame sets it */
    g_signing.accept_unsigned_callback = 0;  /* nothing unsigned is taken */
    st->signing = &g_signing;
    st->signing_streams = &g_streams;
#endif
    g_telem_last = t;
}

void telem_poll(telem_t *t, app_t *app)
{
    uint32_t now = abc_hal_micros();
    uint8_t rx[32];
    size_t n, i;
    mavlink_message_t msg;
    mavlink_status_t status;
    abc_hal_status_t hs;
    if (!t->started) {
        t->started = 1u;
        t->t_sign_us = now;
        t->t_next_us = now;
        t->t_next_hb_us = now;
        t->t_next_text_us = now;
        t->t_next_counts_us = now + TELEM_COUNTS_PERIOD_US;
        t->last_mode = (uint32_t)app->mode;
        abc_hal_status(&hs);
        /* why this boot is not an ordinary one: told once each, one STATUSTEXT per second */
        t->boot_notes = hs.flags & (ABC_HAL_FLAG_WATCHDOG_RESET | ABC_HAL_FLAG_FAULT_RESET |
                                    ABC_HAL_FLAG_CLOCK_FALLBACK);
        t->boot_watchdog_resets = hs.watchdog_resets;
    }
    if (t->boot_notes != 0u && (int32_t)(now - t->t_next_text_us) >= 0) {
        if ((t->boot_notes & ABC_HAL_FLAG_FAULT_RESET) != 0u) {
            send_text(t, MAV_SEVERITY_CRITICAL, "ABC: fault reset (stack guard or CPU fault)");
            t->boot_notes &= ~ABC_HAL_FLAG_FAULT_RESET;
        } else if ((t->boot_notes & ABC_HAL_FLAG_WATCHDOG_RESET) != 0u) {
            /* with the count since power-on, for the logger and the ground station */
            char text[32] = "ABC: watchdog reset #";
            append_u32(text, sizeof(text), t->boot_watchdog_resets);
            send_text(t, MAV_SEVERITY_CRITICAL, text);
            t->boot_notes &= ~ABC_HAL_FLAG_WATCHDOG_RESET;
        } else {
            send_text(t, MAV_SEVERITY_CRITICAL, "ABC: on the backup clock (HSI): thruster held");
            t->boot_notes &= ~ABC_HAL_FLAG_CLOCK_FALLBACK;
        }
        t->t_next_text_us = now + TELEM_TEXT_MIN_US;
    }
    {   /* the signing clock follows the local time between accepted timestamps */
        uint32_t ticks = (now - t->t_sign_us) / SIGN_TICK_US;
        t->t_sign_us += ticks * SIGN_TICK_US;
        g_signing.timestamp += ticks;
    }
    while ((n = abc_hal_uart_read(rx, sizeof(rx))) > 0u) {
        if ((uint32_t)(now - t->t_rx_us) > RX_GAP_US) {
            mavlink_reset_channel_status(MAVLINK_COMM_0);  /* idle: wait for a frame start */
        }
        t->t_rx_us = now;
        for (i = 0u; i < n; ++i) {
            uint8_t r = mavlink_frame_char(MAVLINK_COMM_0, rx[i], &msg, &status);
            if (r == MAVLINK_FRAMING_OK || r == MAVLINK_FRAMING_BAD_SIGNATURE) {
                handle(t, app, &msg, r);
            }
        }
    }
    if ((int32_t)(now - t->t_next_hb_us) >= 0) {
        t->t_next_hb_us = now + TELEM_HB_PERIOD_US;
        send_heartbeat(t, app);
    }
    calib_send(t, app, now);
    if ((app->fault_flags != t->last_faults || (uint32_t)app->mode != t->last_mode) &&
        (int32_t)(now - t->t_next_text_us) >= 0) {
        uint32_t new_faults = app->fault_flags & ~t->last_faults;
        if (new_faults != 0u) {
            send_text(t, MAV_SEVERITY_CRITICAL, (new_faults & APP_FAULT_SENSOR_CRC) ? "ABC: sensor PROM CRC fault" :
                      (new_faults & APP_FAULT_PROM_ZERO) ? "ABC: sensor PROM refused: a zero coefficient" :
                      (new_faults & APP_FAULT_PROM_REPEATED) ? "ABC: sensor PROM refused: repeated words" :
                      (new_faults & APP_FAULT_PROM_PRODUCT) ? "ABC: sensor PROM refused: not the profile's model" :
                      (new_faults & APP_FAULT_SENSOR_GATE) ? "ABC: implausible depth samples (gate)" :
                      (new_faults & APP_FAULT_SENSOR_READING) ? "ABC: sensor reading fault" :
                      (new_faults & APP_FAULT_DEPTH_RANGE) ? "ABC: depth out of range" :
                      (new_faults & APP_FAULT_SAMPLE_TIMEOUT) ? "ABC: sensor timeout" : "ABC: sensor bus fault");
        } else {
            send_text(t, MAV_SEVERITY_INFO, app->mode == APP_MODE_CONTROL ? "ABC: depth control" :
                      app->mode == APP_MODE_FAULT ? "ABC: failsafe, thruster neutral" : "ABC: arming");
        }
        t->last_faults = app->fault_flags;
        t->last_mode = (uint32_t)app->mode;
        t->t_next_text_us = now + TELEM_TEXT_MIN_US;
    }
    if ((int32_t)(now - t->t_next_counts_us) >= 0 && (int32_t)(now - t->t_next_text_us) >= 0) {
        /* the robustness counters, at most every TELEM_COUNTS_PERIOD_US and only when one moved:
         * samples the gate rejected, bus transfers retried, control periods lost to bus errors */
        uint32_t rej = app->gate.rejected, rtr = app->sensor.bus_retries, fail = app->bus_failed_periods;
        t->t_next_counts_us = now + TELEM_COUNTS_PERIOD_US;
        if (rej != t->rep_rejected || rtr != t->rep_retries || fail != t->rep_failed) {
            char text[50] = "ABC: rej ";
            append_u32(text, sizeof(text), rej);
            append_str(text, sizeof(text), " retry ");
            append_u32(text, sizeof(text), rtr);
            append_str(text, sizeof(text), " lost ");
            append_u32(text, sizeof(text), fail);
            send_text(t, MAV_SEVERITY_INFO, text);
            t->rep_rejected = rej;
            t->rep_retries = rtr;
            t->rep_failed = fail;
            t->t_next_text_us = now + TELEM_TEXT_MIN_US;
        }
    }
    if ((int32_t)(now - t->t_next_us) >= 0) {
        mavlink_message_t m;
        static const char name[10] = TELEM_STATE_NAME;  /* char[10] on the wire, zero padded: names the law */
        float v[58];
        uint16_t servo = app->pwm_us;
        uint32_t k;
        t->t_next_us += APP_TELEM_PERIOD_US;
        if ((int32_t)(now - t->t_next_us) >= 0) {
            t->t_next_us = now + APP_TELEM_PERIOD_US;
        }
        mavlink_msg_scaled_pressure_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &m, now / 1000u,
                                              (float)app->pressure_pa * 0.01f, 0.0f, (int16_t)app->temp_centi_c, 0);
        send(t, &m);
        mavlink_msg_servo_output_raw_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &m, now, 0u, servo, 0u,
                                               0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u);
        send(t, &m);
        if (calib_active(&app->cal)) {
            return;   /* calibrating: the record (calib_send) takes the state array's place in the budget */
        }
        for (k = 0u; k < 58u; ++k) {
            v[k] = 0.0f;
        }
        telem_state_values(app, v);
        mavlink_msg_debug_float_array_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, &m, (uint64_t)now,
                                                name, (uint16_t)TELEM_STATE_ARRAY_ID, v);
        send(t, &m);
    }
}
