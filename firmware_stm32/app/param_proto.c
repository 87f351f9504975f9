/*
 * param_proto.c - the MAVLink parameter protocol over params.c: PARAM_REQUEST_LIST (every parameter,
 * paced), PARAM_REQUEST_READ (by id or by index), PARAM_SET (answered with PARAM_VALUE: the new value,
 * or the old one when refused). Every PARAM_VALUE carries its index and the count.
 *
 * Pacing: the PARAM_VALUE stream uses what the periodic streams leave of the link (codegen/telemetry.py:
 * APP_LINK_BPS - APP_BUDGET_FIXED_BPS - rate x APP_BUDGET_PER_HZ_BPS, the _SIGNED figures when signing
 * is built in), as a byte credit; the answer to a PARAM_SET goes at once and is charged to it.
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
#define CREDIT_MAX 64.0f            /* bytes: about one frame, so the stream never bursts */
#define SHARE_MIN (0.05f * APP_LINK_BPS)  /* a floor, should the streams ever take it all */

static uint32_t g_queue[(PARAMS_COUNT + 31u) / 32u];   /* PARAM_VALUE to send, one bit per index */
static uint32_t g_next;                                 /* where the round-robin goes on */
static float g_credit;
static uint32_t g_t_us;
static uint32_t g_errors_seen;

void param_proto_init(void)
{
    memset(g_queue, 0, sizeof(g_queue));
    g_next = 0u;
    g_credit = 0.0f;
    g_t_us = abc_hal_micros();
    g_errors_seen = params_stat(PARAMS_STAT_ERRORS);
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
                                             params_get(&app->ctl, i), MAV_PARAM_TYPE_REAL32,
                                             (uint16_t)PARAMS_COUNT, (uint16_t)i);
}

static void send_now(telem_t *t, const app_t *app, uint32_t i)
{
    mavlink_message_t *m = telem_tx();
    pack_value(m, app, i);
    g_credit -= (float)(mavlink_msg_get_send_buffer_length(m));
    telem_send(t, m);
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
                if (params_set(&app->ctl, (uint32_t)i, s.param_value, gcs_thruster_idle(app)) != 0) {
                    t->rx_refused += 1u;
                }
                t->cmds_applied += 1u;
                send_now(t, app, (uint32_t)i);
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
    uint32_t k, errors;
    if (share < SHARE_MIN) {
        share = SHARE_MIN;
    }
    g_credit += share * (float)(uint32_t)(now - g_t_us) * 1e-6f;
    g_t_us = now;
    if (g_credit > CREDIT_MAX) {
        g_credit = CREDIT_MAX;
    }
    for (k = 0u; k < PARAMS_COUNT; ++k) {
        uint32_t i = (g_next + k) % PARAMS_COUNT;
        if ((g_queue[i / 32u] & (1u << (i % 32u))) != 0u) {
            if (g_credit >= FRAME_MAX) {   /* pack only what goes now: a pack takes a sequence number */
                mavlink_message_t *m = telem_tx();
                pack_value(m, app, i);
                g_credit -= (float)mavlink_msg_get_send_buffer_length(m);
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
}
