/*
 * telemetry.c - MAVLink 2 telemetry and uplink. No registers: abc_hal.h only.
 *
 * Signing (ABC_SIGNING, key from the generated abc_signing_key.h in the build directory) uses the
 * MAVLink C library's own implementation: mavlink_signing_t on channel 0 signs every frame packed
 * for it, and the library's mavlink_signature_check compares the signature of every frame parsed
 * (SHA-256 from the library's mavlink_sha256.h). The streams and the clock are kept here
 * (sign_verdict), not by the library: only the profile's ground-station ids hold a stream slot, the
 * least recently used slot is taken for a new stream, and one frame moves the clock at most TELEM_SIGN_AHEAD_MAX_S
 * ahead once it is set, never to SIGN_TS_MAX or beyond (docs/telemetry.md, "Signing").
 * The signing clock (10 us units since 2015-01-01) starts at the stored floor (sign_save; 0 when none) at boot,
 * advances with abc_hal_micros() and jumps to any newer timestamp of an accepted frame: the newest accepted
 * timestamp plus the time since, as the standard asks of a system without a real-time clock. The
 * ground station's signed heartbeats set it within a second of boot.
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
/* The parser's own status, without signing: the library parses every frame and hands over signed ones
 * with their signature block; sign_verdict judges them. The channel's status (telem_status()) packs. */
static mavlink_status_t g_rx_status;
MAVLINK_HELPER mavlink_message_t *mavlink_get_channel_buffer(uint8_t chan);

#ifdef ABC_SIGNING
/* the library's signature comparison (abc_mavlink.c): with no stream table it stops after the signature,
 * last_status BAD_SIGNATURE or NO_STREAMS (the signature matched) */
MAVLINK_HELPER bool mavlink_signature_check(mavlink_signing_t *signing, mavlink_signing_streams_t *signing_streams,
                                            const mavlink_message_t *msg);
#define SIGN_STREAMS 8u                                   /* stream slots, ground-station ids only */
#define SIGN_TS_MAX ((uint64_t)1 << 47)                   /* 2059: no accepted timestamp at or past it */
#define SIGN_AHEAD_MAX ((uint64_t)TELEM_SIGN_AHEAD_MAX_S * (1000000u / SIGN_TICK_US))
#define SIGN_STALE_MAX ((uint64_t)TELEM_SIGN_STALE_MAX_S * (1000000u / SIGN_TICK_US))
#define SIGN_SAVE ((uint64_t)TELEM_SIGN_SAVE_S * (1000000u / SIGN_TICK_US))
static struct {
    uint64_t ts;          /* the newest accepted timestamp of the stream */
    uint32_t used;        /* g_sign_uses at its last accepted frame: the least recently used goes first */
    uint8_t sysid, compid, link_id, valid;
} g_sstream[SIGN_STREAMS];
static uint32_t g_sign_uses;
static uint8_t g_sign_clock_set; /* a ground-station frame has set the clock since boot */
static uint64_t g_sign_floor;    /* refused at or below: the stored clock + SIGN_SAVE (0: nothing stored) */
static uint64_t g_sign_saved;    /* the clock as last given to the parameter store */
#endif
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
void telem_append_str(char *s, size_t n, const char *a)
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
void telem_append_u32(char *s, size_t n, uint32_t v)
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
    if (sysid == APP_RT(gcs_sysid) || (sysid != 0u && sysid == param_proto_gcs_pending())) {
        return 1;   /* the first ground station: parameter SYSID_MYGCS (and a new value until it is heard) */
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
    if (p.target_system == 0u) {   /* broadcast: a set-point names the vehicle it is for */
        t->rx_refused += 1u;
        t->cmds_applied += 1u;
        telem_ack(t, ACK_SETPOINT_CMD, MAV_RESULT_DENIED, (int32_t)p.time_boot_ms, msg->sysid, msg->compid);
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

/* what a frame that passed its CRC is, under the uplink policy: 0 accepted, else the counter it is refused under */
enum rx_verdict { RXV_OK = 0, RXV_MAVLINK1, RXV_OVERSIZE, RXV_UNSIGNED, RXV_BAD_SIGNATURE, RXV_FUTURE, RXV_BEFORE_FLOOR,
                  RXV_REPLAYED, RXV_STALE, RXV_SIGNED_NO_KEY, RXV_NOT_GCS };

#ifdef ABC_SIGNING
/* The signature, then (ground-station ids only) the timestamp against the frame's stream and the clock. */
static int sign_verdict(const mavlink_message_t *msg)
{
    const uint8_t *sig = msg->signature;   /* link id, timestamp (6 bytes, little endian), signature */
    uint64_t ts = 0u;
    uint32_t i, k = SIGN_STREAMS;
    if ((msg->incompat_flags & MAVLINK_IFLAG_SIGNED) == 0u) {
        return RXV_UNSIGNED;
    }
    g_signing.last_status = MAVLINK_SIGNING_STATUS_NONE;
    (void)mavlink_signature_check(&g_signing, (mavlink_signing_streams_t *)0, msg);
    if (g_signing.last_status != MAVLINK_SIGNING_STATUS_NO_STREAMS) {
        return RXV_BAD_SIGNATURE;
    }
    if (!from_gcs(msg->sysid)) {
        return RXV_NOT_GCS;        /* another system with the key: it takes no slot and moves no clock */
    }
    for (i = 6u; i > 0u; --i) {
        ts = (ts << 8) | sig[i];
    }
    if (ts >= SIGN_TS_MAX || (g_sign_clock_set && ts > g_signing.timestamp + SIGN_AHEAD_MAX)) {
        return RXV_FUTURE;
    }
    if (ts <= g_sign_floor) {
        return RXV_BEFORE_FLOOR;   /* signed before the last boot, or within the interval the store may lag */
    }
    for (i = 0u; i < SIGN_STREAMS; ++i) {
        if (g_sstream[i].valid && g_sstream[i].sysid == msg->sysid && g_sstream[i].compid == msg->compid &&
            g_sstream[i].link_id == sig[0]) {
            k = i;
            break;
        }
    }
    if (k < SIGN_STREAMS) {
        if (ts <= g_sstream[k].ts) {
            return RXV_REPLAYED;
        }
    } else {
        uint32_t age = 0u;
        if (ts + SIGN_STALE_MAX < g_signing.timestamp) {
            return RXV_STALE;
        }
        for (i = 0u; i < SIGN_STREAMS; ++i) {   /* a free slot, else the least recently used */
            if (!g_sstream[i].valid) {
                k = i;
                break;
            }
            if ((uint32_t)(g_sign_uses - g_sstream[i].used) >= age) {
                age = g_sign_uses - g_sstream[i].used;
                k = i;
            }
        }
        g_sstream[k].valid = 1u;
        g_sstream[k].sysid = msg->sysid;
        g_sstream[k].compid = msg->compid;
        g_sstream[k].link_id = sig[0];
    }
    g_sstream[k].ts = ts;
    g_sstream[k].used = ++g_sign_uses;
    if (ts > g_signing.timestamp) {
        g_signing.timestamp = ts;
    }
    g_sign_clock_set = 1u;
    return RXV_OK;
}

/* After an accepted ground-station frame, before it is acted on: the clock into the parameter store once it
 * moved more than SIGN_SAVE since the last time, so that every timestamp accepted is at most the stored value +
 * SIGN_SAVE (a record that waits for its erase is written by params_flush, with the newest value). */
static void sign_save(telem_t *t, const app_t *app)
{
    if (g_signing.timestamp > g_sign_saved + SIGN_SAVE) {
        g_sign_saved = g_signing.timestamp;
        t->sign_saves += 1u;
        (void)params_sign_store(g_sign_saved, gcs_thruster_idle(app));
    }
}
#endif

static int verdict(const mavlink_message_t *msg)
{
    const mavlink_msg_entry_t *e;
    if (msg->magic != MAVLINK_STX) {
        return RXV_MAVLINK1;
    }
    /* a payload longer than the message's (the library's MAVLINK_CHECK_MESSAGE_LENGTH would also refuse the
     * shorter ones MAVLink 2 makes by trimming trailing zeros) */
    e = mavlink_get_msg_entry(msg->msgid);
    if (e == 0 || msg->len > e->max_msg_len) {
        return RXV_OVERSIZE;
    }
#ifdef ABC_SIGNING
    return sign_verdict(msg);
#else
    if ((msg->incompat_flags & MAVLINK_IFLAG_SIGNED) != 0u) {
        return RXV_SIGNED_NO_KEY;   /* no key to check it with: a signature nobody can verify is no better than none */
    }
    return from_gcs(msg->sysid) ? RXV_OK : RXV_NOT_GCS;
#endif
}

/* The uplink policy: a command is acted on only if it passes every check, in this order (a refused
 * one is counted once, under the first check it fails, and not answered). */
static void handle(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    int v = verdict(msg);   /* for every frame: with a key, a ground station's valid one moves the clock */
    if (v == RXV_OK) {
        t->rx_frames += 1u;
#ifdef ABC_SIGNING
        sign_save(t, app);
#endif
        param_proto_heard(app, msg->sysid);   /* a new SYSID_MYGCS takes effect once its station is heard */
        /* ---- calibration (calib.h): the ground station's HEARTBEAT is its dead-man's switch ---- */
        if (msg->msgid == MAVLINK_MSG_ID_HEARTBEAT) {
            calib_gcs_heartbeat(&app->cal, abc_hal_micros());
        }
        /* ---- end calibration ---- */
    }
    if (!is_command(msg->msgid)) {
        return;
    }
    switch (v) {
    case RXV_OK: break;
    case RXV_MAVLINK1: t->rx_mavlink1 += 1u; return;
    case RXV_OVERSIZE: t->rx_oversize += 1u; return;
    case RXV_UNSIGNED: t->rx_unsigned += 1u; return;
    case RXV_BAD_SIGNATURE: t->rx_bad_signature += 1u; return;
    case RXV_FUTURE: t->rx_future += 1u; return;
    case RXV_BEFORE_FLOOR: t->rx_before_floor += 1u; return;
    case RXV_REPLAYED: t->rx_replayed += 1u; return;
    case RXV_STALE: t->rx_stale += 1u; return;
    case RXV_SIGNED_NO_KEY: t->rx_signed_no_key += 1u; return;
    default: t->rx_not_gcs += 1u; return;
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
    case TELEM_COUNT_RX_FUTURE: return t->rx_future;
    case TELEM_COUNT_RX_OVERSIZE: return t->rx_oversize;
#ifdef ABC_SIGNING
    case TELEM_COUNT_RX_BEFORE_FLOOR: return t->rx_before_floor;
    case TELEM_COUNT_SIGN_SAVES: return t->sign_saves;
    case TELEM_COUNT_SIGN_FLOOR_LO: return (uint32_t)(g_sign_floor & 0xFFFFFFFFu);
    case TELEM_COUNT_SIGN_FLOOR_HI: return (uint32_t)(g_sign_floor >> 32);
#endif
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
    memset(&g_rx_status, 0, sizeof(g_rx_status));   /* no signing: sign_verdict judges signed frames */
#ifdef ABC_SIGNING
    memset(g_sstream, 0, sizeof(g_sstream));
    g_sign_uses = 0u;
    g_sign_clock_set = 0u;
    memcpy(g_signing.secret_key, k_signing_key, sizeof(g_signing.secret_key));
    g_signing.flags = MAVLINK_SIGNING_FLAG_SIGN_OUTGOING;
    g_signing.link_id = 0u;
    /* no clock: it starts at the stored floor (nothing stored: 0) and the first accepted ground-station frame
     * sets it; not further, or the ground station's first frames after a long power-off would be stale */
    g_sign_saved = params_sign_ts();
    if (g_sign_saved >= SIGN_TS_MAX) {
        g_sign_saved = 0u;               /* no accepted timestamp is that high: not ours */
    }
    g_sign_floor = g_sign_saved != 0u ? g_sign_saved + SIGN_SAVE : 0u;
    g_signing.timestamp = g_sign_floor;
    g_signing.accept_unsigned_callback = 0;
    st->signing = &g_signing;                /* signs what is packed; nothing unsigned is taken (sign_verdict) */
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
                                    ABC_HAL_FLAG_CLOCK_FALLBACK | ABC_HAL_FLAG_PARAM_MAP);
        t->boot_watchdog_resets = hs.watchdog_resets;
    }
    if (t->boot_notes != 0u && text_ready(t, now)) {
        if ((t->boot_notes & ABC_HAL_FLAG_FAULT_RESET) != 0u) {
            send_text(t, MAV_SEVERITY_CRITICAL, "ABC: fault reset (stack guard or CPU fault)");
            t->boot_notes &= ~ABC_HAL_FLAG_FAULT_RESET;
        } else if ((t->boot_notes & ABC_HAL_FLAG_WATCHDOG_RESET) != 0u) {
            /* with the count since power-on, for the logger and the ground station */
            char text[32] = "ABC: watchdog reset #";
            telem_append_u32(text, sizeof(text), t->boot_watchdog_resets);
            send_text(t, MAV_SEVERITY_CRITICAL, text);
            t->boot_notes &= ~ABC_HAL_FLAG_WATCHDOG_RESET;
        } else if ((t->boot_notes & ABC_HAL_FLAG_CLOCK_FALLBACK) != 0u) {
            send_text(t, MAV_SEVERITY_CRITICAL, "ABC: on the backup clock (HSI): thruster held");
            t->boot_notes &= ~ABC_HAL_FLAG_CLOCK_FALLBACK;
        } else {
            send_text(t, MAV_SEVERITY_ERROR, "ABC: params: flash map unknown, not stored");
            t->boot_notes &= ~ABC_HAL_FLAG_PARAM_MAP;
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
            g_rx_status.parse_state = MAVLINK_PARSE_STATE_IDLE;  /* idle: wait for a frame start */
        }
        t->t_rx_us = now;
        for (i = 0u; i < n; ++i) {
            if (mavlink_frame_char_buffer(mavlink_get_channel_buffer(MAVLINK_COMM_0), &g_rx_status, rx[i], &msg,
                                          &status) == MAVLINK_FRAMING_OK) {
                handle(t, app, &msg);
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
            telem_append_u32(text, sizeof(text), rej);
            telem_append_str(text, sizeof(text), " retry ");
            telem_append_u32(text, sizeof(text), rtr);
            telem_append_str(text, sizeof(text), " lost ");
            telem_append_u32(text, sizeof(text), fail);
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
