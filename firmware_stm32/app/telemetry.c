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
#include "gcs.h"
#include "gcs_link.h"
#include "params.h"
#include "telem_link.h"

#ifdef ABC_SIGNING
#include "abc_signing_key.h"
static const uint8_t k_signing_key[32] = ABC_SIGNING_KEY_BYTES;
#endif

#define TELEM_HB_PERIOD_US 1000000u   /* HEARTBEAT, SYS_STATUS and VFR_HUD: 1 Hz */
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

/* the last set-point acted on, to answer its retries without acting again (commands: gcs.c) */
static struct {
    uint8_t valid, sysid, compid, result, frame;
    uint16_t type_mask;
    uint32_t time_boot_ms;
    float z;
} g_last_sp;

/* every frame sent is packed here and sent at once (one buffer instead of one per function on the stack) */
static mavlink_message_t g_tx;

mavlink_message_t *telem_tx(void)
{
    return &g_tx;
}

mavlink_status_t *telem_status(void)
{
    return mavlink_get_channel_status(MAVLINK_COMM_0);
}

void telem_send(telem_t *t, const mavlink_message_t *msg)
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
    mavlink_message_t *msg = telem_tx();
    char buf[50];
    size_t i;
    for (i = 0u; i < sizeof(buf); ++i) {
        buf[i] = '\0';
    }
    for (i = 0u; i < sizeof(buf) && text[i] != '\0'; ++i) {
        buf[i] = text[i];
    }
    mavlink_msg_statustext_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, msg, severity, buf, 0u, 0u);
    telem_send(t, msg);
}

/* tag (COMMAND_ACK.result_param2): which command of its kind the ack answers, so that a late ack of
 * a retried command does not settle the next one: a set-point's time_boot_ms, 1 + param1 for an
 * arm/disarm, 0 otherwise (docs/telemetry.md, "Reliability") */
void telem_ack(telem_t *t, uint16_t command, uint8_t result, int32_t tag, uint8_t to_sys, uint8_t to_comp)
{
    mavlink_message_t *msg = telem_tx();
    mavlink_msg_command_ack_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, msg, command, result, 0u, tag,
                                      to_sys, to_comp);
    telem_send(t, msg);
    t->acks_sent += 1u;
}

int telem_for_us(uint8_t sys, uint8_t comp)
{
    return (sys == APP_MAV_SYSID || sys == 0u) && (comp == TELEM_COMPID || comp == 0u);
}

static int from_gcs(uint8_t sysid)
{
    uint32_t i;
    if (sysid == APP_RT(gcs_sysid)) {   /* the first ground station: parameter SYSID_MYGCS */
        return 1;
    }
    for (i = 1u; i < (uint32_t)APP_GCS_SYSID_N; ++i) {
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

static void handle_setpoint(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    mavlink_set_position_target_local_ned_t p;
    float z_um;
    uint8_t result;
    mavlink_msg_set_position_target_local_ned_decode(msg, &p);
    if (!telem_for_us(p.target_system, p.target_component)) {
        return;
    }
    /* a resend of the last set-point (the sender keeps time_boot_ms across its retries) */
    if (g_last_sp.valid && g_last_sp.sysid == msg->sysid && g_last_sp.compid == msg->compid &&
        g_last_sp.time_boot_ms == p.time_boot_ms && g_last_sp.frame == p.coordinate_frame &&
        g_last_sp.type_mask == p.type_mask && same_floats(&g_last_sp.z, &p.z, 1u)) {
        t->rx_duplicates += 1u;
        telem_ack(t, ACK_SETPOINT_CMD, g_last_sp.result, (int32_t)p.time_boot_ms, msg->sysid, msg->compid);
        return;
    }
    z_um = p.z * 1e6f;
    /* z must be finite (NaN fails both comparisons) and inside the profile's limits */
    if (p.coordinate_frame == MAV_FRAME_LOCAL_NED && (p.type_mask & POSITION_TARGET_TYPEMASK_Z_IGNORE) == 0u &&
        z_um >= (float)APP_RT(setpoint_min_um) && z_um <= (float)APP_RT(setpoint_max_um)) {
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
    telem_ack(t, ACK_SETPOINT_CMD, result, (int32_t)p.time_boot_ms, msg->sysid, msg->compid);
}

/* the messages the vehicle acts on or answers: each must pass the uplink policy */
static int is_command(uint32_t msgid)
{
    switch (msgid) {
    case MAVLINK_MSG_ID_COMMAND_LONG: case MAVLINK_MSG_ID_COMMAND_INT: case MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
    case MAVLINK_MSG_ID_SET_MODE: case MAVLINK_MSG_ID_PARAM_REQUEST_LIST: case MAVLINK_MSG_ID_PARAM_REQUEST_READ:
    case MAVLINK_MSG_ID_PARAM_SET: case MAVLINK_MSG_ID_MISSION_REQUEST_LIST: case MAVLINK_MSG_ID_PING:
    case MAVLINK_MSG_ID_TIMESYNC: case MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
        return 1;
    default:
        return 0;
    }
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
    if (msg->msgid == MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED) {
        handle_setpoint(t, app, msg);
    } else if (!gcs_handle(t, app, msg)) {
        (void)param_proto_handle(t, app, msg);
    }
}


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
    gcs_init();
    param_proto_init();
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
    t->text_tokens = APP_TEXT_BURST;
    switch ((params_origin_t)params_stat(PARAMS_STAT_ORIGIN)) {   /* where this boot's parameters came from */
    case PARAMS_FALLBACK_CRC:
        telem_note(t, MAV_SEVERITY_CRITICAL, "ABC: params: bad CRC in flash, profile values");
        break;
    case PARAMS_FALLBACK_LAYOUT:
        telem_note(t, MAV_SEVERITY_WARNING, "ABC: params: stored set of another layout, profile values");
        break;
    default:
        break;
    }
}

void telem_note(telem_t *t, uint8_t severity, const char *text)
{
    size_t i;
    for (i = 0u; i + 1u < sizeof(t->note) && text[i] != '\0'; ++i) {
        t->note[i] = text[i];
    }
    t->note[i] = '\0';
    t->note_severity = severity;
    t->note_pending = 1u;
}

/* the STATUSTEXT budget: at most one a second, at most APP_TEXT_BURST in a row, then one every
 * APP_TEXT_PERIOD_US (codegen/telemetry.py STATUSTEXT_PER_S) */
static int text_ready(telem_t *t, uint32_t now)
{
    while (t->text_tokens < APP_TEXT_BURST && (uint32_t)(now - t->t_text_refill_us) >= APP_TEXT_PERIOD_US) {
        t->text_tokens += 1u;
        t->t_text_refill_us += APP_TEXT_PERIOD_US;
    }
    if (t->text_tokens >= APP_TEXT_BURST) {
        t->t_text_refill_us = now;
    }
    return t->text_tokens > 0u && (int32_t)(now - t->t_next_text_us) >= 0;
}

static void text_used(telem_t *t, uint32_t now)
{
    if (t->text_tokens >= APP_TEXT_BURST) {
        t->t_text_refill_us = now;
    }
    t->text_tokens -= 1u;
    t->t_next_text_us = now + TELEM_TEXT_MIN_US;
}

/* ---- calibration (calib.h): its record frames as they fill, and its texts (start, refusal, end)
 * ahead of the others, within the one-per-second STATUSTEXT budget ---- */
static __attribute__((noinline)) void calib_send(telem_t *t, app_t *app, uint32_t now)
{
    float data[58];
    char text[CALIB_TEXT_LEN];
    uint8_t severity;
    static const char name[10] = CAL_REC_NAME;
    if (calib_take_frame(&app->cal, data)) {
        mavlink_message_t *m = telem_tx();
        mavlink_msg_debug_float_array_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, m, (uint64_t)now, name,
                                                (uint16_t)CAL_REC_ARRAY_ID, data);
        telem_send(t, m);
    }
    if (app->cal.text_pending && text_ready(t, now) && calib_take_text(&app->cal, text, &severity)) {
        send_text(t, severity, text);
        text_used(t, now);
    }
}
/* ---- end calibration ---- */

/* The telemetry period's frames (its own function: its buffers are not on the stack while a request is
 * handled) */
static __attribute__((noinline)) void send_state(telem_t *t, const app_t *app, uint32_t now)
{
    mavlink_message_t *m = telem_tx();
    static const char name[10] = TELEM_STATE_NAME;  /* char[10] on the wire, zero padded: names the law */
    float v[58];
    uint16_t servo = app->pwm_us;
    uint32_t k;
    t->t_next_us += APP_RT(telem_period_us);   /* parameter TELEM_RATE_HZ: takes effect at once */
    if ((int32_t)(now - t->t_next_us) >= 0) {
        t->t_next_us = now + APP_RT(telem_period_us);
    }
    if (t->detail_n % APP_DETAIL_DIV == 0u) {   /* the raw values at a fraction of the state's rate */
        mavlink_msg_scaled_pressure_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, m, now / 1000u,
                                              (float)app->pressure_pa * 0.01f, 0.0f, (int16_t)app->temp_centi_c, 0);
        telem_send(t, m);
        mavlink_msg_servo_output_raw_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, m, now, 0u, servo, 0u,
                                               0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u);
        telem_send(t, m);
    }
    t->detail_n += 1u;
    if (calib_active(&app->cal)) {
        return;   /* calibrating: the record (calib_send) takes the state array's place in the budget */
    }
    for (k = 0u; k < 58u; ++k) {
        v[k] = 0.0f;
    }
    telem_state_values(app, v);
    mavlink_msg_debug_float_array_pack_chan(APP_MAV_SYSID, TELEM_COMPID, MAVLINK_COMM_0, m, (uint64_t)now,
                                            name, (uint16_t)TELEM_STATE_ARRAY_ID, v);
    telem_send(t, m);
}

void telem_poll(telem_t *t, app_t *app)
{
    uint32_t now = abc_hal_micros();
    uint8_t rx[32];
    size_t n, i;
    mavlink_message_t msg;   /* the frame being parsed (frames sent are packed into telem_tx()) */
    mavlink_status_t status;
    abc_hal_status_t hs;
    if (!t->started) {
        t->started = 1u;
        t->t_sign_us = now;
        /* the state frames half a period after the 1 Hz group: two smaller bursts instead of one (an ack
         * waits behind less) */
        t->t_next_us = now + APP_RT(telem_period_us) / 2u;
        t->t_next_hb_us = now;
        t->t_next_text_us = now;
        t->t_text_refill_us = now;
        t->t_load_us = now;
        t->t_next_counts_us = now + TELEM_COUNTS_PERIOD_US;
        t->last_mode = (uint32_t)app->mode;
        abc_hal_status(&hs);
        /* why this boot is not an ordinary one: told once each, one STATUSTEXT per second */
        t->boot_notes = hs.flags & (ABC_HAL_FLAG_WATCHDOG_RESET | ABC_HAL_FLAG_FAULT_RESET |
                                    ABC_HAL_FLAG_CLOCK_FALLBACK);
        t->boot_watchdog_resets = hs.watchdog_resets;
    }
    if (t->boot_notes != 0u && text_ready(t, now)) {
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
        text_used(t, now);
    }
    if (t->note_pending && text_ready(t, now)) {   /* a note of the parameter store */
        send_text(t, t->note_severity, t->note);
        t->note_pending = 0u;
        text_used(t, now);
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
        gcs_send_heartbeat(t, app);
        gcs_send_sys_status(t, app, now);
        gcs_send_vfr_hud(t, app);
    }
    calib_send(t, app, now);
    if ((app->fault_flags != t->last_faults || (uint32_t)app->mode != t->last_mode) && text_ready(t, now)) {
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
        text_used(t, now);
    }
    if ((int32_t)(now - t->t_next_counts_us) >= 0 && text_ready(t, now)) {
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
            text_used(t, now);
        }
    }
    if ((int32_t)(now - t->t_next_us) >= 0) {
        send_state(t, app, now);
    }
    param_proto_poll(t, app, now);
    /* the busy time of this pass (app_step's start to here), for SYS_STATUS.load */
    t->busy_us += abc_hal_micros() - app->t_pass_us;
}
