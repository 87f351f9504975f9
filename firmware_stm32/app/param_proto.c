/*
 * param_proto.c - the MAVLink parameter protocol over params.c: PARAM_REQUEST_LIST (every parameter,
 * paced), PARAM_REQUEST_READ (by id or by index), PARAM_SET (answered with PARAM_VALUE: the new value,
 * or the old one when refused). Every PARAM_VALUE carries its index and the count.
 *
 * Pacing: the PARAM_VALUE stream uses what the periodic streams leave of the link (codegen/telemetry.py:
 * APP_LINK_BPS - APP_BUDGET_FIXED_BPS - rate x APP_BUDGET_PER_HZ_BPS, the _SIGNED figures when signing
 * is built in), as a byte credit in integer milli-bytes between a floor of minus one frame and about one
 * frame. The answer to a PARAM_SET goes at once while the credit is not negative (and is charged to it);
 * otherwise it joins the paced stream as its parameter's bit, so that a burst of PARAM_SETs costs the link
 * at most its share and the list goes on (each parameter once per round).
 *
 * Write coalescing (params.h): the changes the write window held are counted (PARAMS_STAT_COALESCED) and told
 * at most every PARAM_COALESCED_NOTE_S when the count moved: STATUSTEXT "ABC: params: held H writes W".
 *
 * SYSID_MYGCS: a new value is held (and answered) but takes effect, and is stored, only once a frame from
 * that system id has passed the uplink policy within PARAM_GCS_CONFIRM_S; otherwise it is dropped, the
 * value in force is sent again and a STATUSTEXT says so (docs/telemetry.md, "Parameters").
 */
#include <string.h>

#include "abc_hal.h"
#include "gcs_link.h"
#include "params.h"

#ifdef ABC_SIGNING
#define BUDGET_FIXED APP_BUDGET_FIXED_BPS_SIGNED
#define BUDGET_PER_HZ APP_BUDGET_PER_HZ_BPS_SIGNED
#else
#define BUDGET_FIXED APP_BUDGET_FIXED_BPS
#define BUDGET_PER_HZ APP_BUDGET_PER_HZ_BPS
#endif
/* the longest PARAM_VALUE frame (every field non-zero; signed: + 13) */
#ifdef ABC_SIGNING
#define FRAME_MAX ((float)(MAVLINK_MSG_ID_PARAM_VALUE_LEN + MAVLINK_NUM_NON_PAYLOAD_BYTES + MAVLINK_SIGNATURE_BLOCK_LEN))
#else
#define FRAME_MAX ((float)(MAVLINK_MSG_ID_PARAM_VALUE_LEN + MAVLINK_NUM_NON_PAYLOAD_BYTES))
#endif
#define CREDIT_MAX 64000           /* milli-bytes: about one frame, so the stream never bursts */
#define CREDIT_MIN (-(int32_t)(FRAME_MAX * 1000.0f))   /* the floor: at most one frame of debt */
#define SHARE_MIN (0.05f * APP_LINK_BPS)  /* a floor, should the streams ever take it all */
#define REFILL_DT_MAX_US 1000000u
#define PARAM_COALESCED_NOTE_S 10u   /* a longer gap between passes refills as much as 1 s (the credit is full by then) */

static uint32_t g_queue[(PARAMS_COUNT + 31u) / 32u];   /* PARAM_VALUE to send, one bit per index */
static uint32_t g_next;                                 /* where the round-robin goes on */
static int32_t g_credit;                                /* milli-bytes, CREDIT_MIN .. CREDIT_MAX */
static uint32_t g_credit_rem;                           /* the refill's remainder (milli-byte x us) */
static uint32_t g_t_us;
static uint32_t g_errors_seen;
static uint32_t g_coalesced_seen;                       /* PARAMS_STAT_COALESCED as last told */
static uint32_t g_t_coalesced_us;                       /* when it was last told */
static struct {
    float value;      /* SYSID_MYGCS waiting to be heard */
    uint32_t t_us;    /* when it was set */
    uint8_t id;       /* 0: none waits */
} g_gcs_pending;

void param_proto_init(void)
{
    memset(g_queue, 0, sizeof(g_queue));
    g_next = 0u;
    g_credit = 0;
    g_credit_rem = 0u;
    g_t_us = abc_hal_micros();
    g_errors_seen = params_stat(PARAMS_STAT_ERRORS);
    g_coalesced_seen = params_stat(PARAMS_STAT_COALESCED);
    g_t_coalesced_us = g_t_us;
    memset(&g_gcs_pending, 0, sizeof(g_gcs_pending));
}

static void charge(uint16_t len)
{
    int32_t c = g_credit - 1000 * (int32_t)len;
    g_credit = c < CREDIT_MIN ? CREDIT_MIN : c;
}

uint8_t param_proto_gcs_pending(void)
{
    return g_gcs_pending.id;
}

void param_proto_heard(app_t *app, uint8_t sysid)
{
    if (g_gcs_pending.id != 0u && sysid == g_gcs_pending.id) {
        g_gcs_pending.id = 0u;
        (void)params_set(&app->ctl, (uint32_t)APP_PARAM_SYSID_MYGCS, g_gcs_pending.value, gcs_thruster_idle(app));
    }
}

static void enqueue(uint32_t i)
{
    g_queue[i / 32u] |= 1u << (i % 32u);
}

static uint16_t pack_value(mavlink_message_t *m, const app_t *app, uint32_t i)
{
    char id[16];
    const char *name = params_name(i);
    uint32_t k;
    memset(id, 0, sizeof(id));
    for (k = 0u; k < sizeof(id) && name[k] != '\0'; ++k) {   /* char[16], NUL-padded, no terminator when 16 long */
        id[k] = name[k];
    }
    return mavlink_msg_param_value_pack_status(APP_MAV_SYSID, TELEM_COMPID, telem_status(), m, id,
                                             (i == (uint32_t)APP_PARAM_SYSID_MYGCS && g_gcs_pending.id != 0u) ?
                                             g_gcs_pending.value : params_get(&app->ctl, i), MAV_PARAM_TYPE_REAL32,
                                             (uint16_t)PARAMS_COUNT, (uint16_t)i);
}

/* the answer to a PARAM_SET: at once while the credit lasts, else in the paced stream */
static void answer(telem_t *t, const app_t *app, uint32_t i)
{
    mavlink_message_t *m = telem_tx();
    if (g_credit < 0) {
        enqueue(i);
        return;
    }
    pack_value(m, app, i);
    charge(mavlink_msg_get_send_buffer_length(m));
    telem_send(t, m);
}

/* A PARAM_SET's value: 0 taken (applied and stored, or SYSID_MYGCS held until heard), -1 refused */
static int set_value(app_t *app, uint32_t i, const mavlink_param_set_t *s)
{
    if (s->target_system == 0u || s->param_type != MAV_PARAM_TYPE_REAL32) {
        return -1;   /* broadcast (one fleet key: a PARAM_SET names its vehicle), or not the type every parameter is */
    }
    if (i == (uint32_t)APP_PARAM_SYSID_MYGCS) {
        if (params_check(i, s->param_value) != 0) {
            return -1;
        }
        g_gcs_pending.id = 0u;
        if (s->param_value != params_get(&app->ctl, i)) {
            g_gcs_pending.value = s->param_value;
            g_gcs_pending.id = (uint8_t)s->param_value;   /* a whole number 1 .. 255 (params_check) */
            g_gcs_pending.t_us = abc_hal_micros();
        }
        return 0;
    }
    return params_set(&app->ctl, i, s->param_value, gcs_thruster_idle(app));
}

int param_proto_handle(telem_t *t, app_t *app, const mavlink_message_t *msg)
{
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_PARAM_REQUEST_LIST: {
        mavlink_param_request_list_t r;
        uint32_t i;
        mavlink_msg_param_request_list_decode(msg, &r);
        if (telem_for_us(r.target_system, r.target_component)) {
            for (i = 0u; i < PARAMS_COUNT; ++i) {
                enqueue(i);
            }
            g_next = 0u;
        }
        return 1;
    }
    case MAVLINK_MSG_ID_PARAM_REQUEST_READ: {
        mavlink_param_request_read_t r;
        int32_t i;
        mavlink_msg_param_request_read_decode(msg, &r);
        if (telem_for_us(r.target_system, r.target_component)) {
            i = r.param_index >= 0 ? (int32_t)r.param_index : params_find(r.param_id);
            if (i >= 0 && (uint32_t)i < PARAMS_COUNT) {
                enqueue((uint32_t)i);   /* an unknown id or index: no answer (the protocol's rule) */
            }
        }
        return 1;
    }
    case MAVLINK_MSG_ID_PARAM_SET: {
        mavlink_param_set_t s;
        int32_t i;
        mavlink_msg_param_set_decode(msg, &s);
        if (telem_for_us(s.target_system, s.target_component)) {
            i = params_find(s.param_id);
            if (i >= 0) {
                /* accepted: applied and stored; refused: nothing changes. Either way the value in force. */
                if (set_value(app, (uint32_t)i, &s) != 0) {
                    t->rx_refused += 1u;
                }
                t->cmds_applied += 1u;
                answer(t, app, (uint32_t)i);
            }
        }
        return 1;
    }
    default:
        return 0;
    }
}

void param_proto_poll(telem_t *t, app_t *app, uint32_t now)
{
    float rate_hz = 1e6f / (float)APP_RT(telem_period_us);
    float share = APP_LINK_BPS - (BUDGET_FIXED + rate_hz * BUDGET_PER_HZ);
    uint32_t k, errors, dt = now - g_t_us;
    uint64_t acc;
    if (share < SHARE_MIN) {
        share = SHARE_MIN;
    }
    /* the refill in integers: share (milli-bytes per second, at most APP_LINK_BPS x 1000) x dt (us), and the
     * remainder kept, so that nothing rounds away however deep the credit is */
    acc = (uint64_t)(uint32_t)(share * 1000.0f) * (dt < REFILL_DT_MAX_US ? dt : REFILL_DT_MAX_US) + g_credit_rem;
    g_credit_rem = (uint32_t)(acc % 1000000u);
    acc /= 1000000u;
    g_credit = acc >= (uint64_t)(CREDIT_MAX - g_credit) ? CREDIT_MAX : g_credit + (int32_t)acc;
    g_t_us = now;
    if (g_gcs_pending.id != 0u && (uint32_t)(now - g_gcs_pending.t_us) >= PARAM_GCS_CONFIRM_S * 1000000u) {
        g_gcs_pending.id = 0u;     /* not heard: the value in force stays, and is said again */
        enqueue((uint32_t)APP_PARAM_SYSID_MYGCS);
        telem_note(t, MAV_SEVERITY_WARNING, "ABC: SYSID_MYGCS not heard: kept");
    }
    for (k = 0u; k < PARAMS_COUNT; ++k) {
        uint32_t i = (g_next + k) % PARAMS_COUNT;
        if ((g_queue[i / 32u] & (1u << (i % 32u))) != 0u) {
            if (g_credit >= (int32_t)(FRAME_MAX * 1000.0f)) {   /* pack only what goes now: a pack takes a sequence number */
                mavlink_message_t *m = telem_tx();
                pack_value(m, app, i);
                charge(mavlink_msg_get_send_buffer_length(m));
                g_queue[i / 32u] &= ~(1u << (i % 32u));
                g_next = (i + 1u) % PARAMS_COUNT;
                telem_send(t, m);
            }
            break;
        }
    }
    params_flush(gcs_thruster_idle(app));   /* a record that waited for the thruster to stop */
    errors = params_stat(PARAMS_STAT_ERRORS);
    if (errors != g_errors_seen) {
        g_errors_seen = errors;
        telem_note(t, MAV_SEVERITY_ERROR, "ABC: params: flash write failed, kept in RAM");
    }
    errors = params_stat(PARAMS_STAT_COALESCED);
    if (errors != g_coalesced_seen && !t->note_pending &&
        (uint32_t)(now - g_t_coalesced_us) >= PARAM_COALESCED_NOTE_S * 1000000u) {
        /* the write window at work (a flood, or a tuning script): changes held, records written, since boot */
        char text[50] = "ABC: params: held ";
        g_coalesced_seen = errors;
        g_t_coalesced_us = now;
        telem_append_u32(text, sizeof(text), errors);
        telem_append_str(text, sizeof(text), " writes ");
        telem_append_u32(text, sizeof(text), params_stat(PARAMS_STAT_WRITES));
        telem_note(t, MAV_SEVERITY_INFO, text);
    }
}
