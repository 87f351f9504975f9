/*
 * calib.c - the calibration procedure (calib.h). Portable: no HAL, no registers; time comes in.
 */
#include "calib.h"

#include "abc_app_config.h"

static const calib_entry_t k_table[CAL_N_ENTRIES] = CAL_TABLE_INIT;

#define MS_US 1000u
#define DEPTH_HALF (1 << (CAL_REC_DEPTH_BITS - 1))

/* ---- small text helpers (the STATUSTEXTs) -------------------------------------------------- */
static void text_clear(calib_t *c)
{
    uint32_t i;
    for (i = 0u; i < CALIB_TEXT_LEN; ++i) {
        c->text[i] = '\0';
    }
}

static void text_add(calib_t *c, const char *a)
{
    uint32_t len = 0u;
    while (len < CALIB_TEXT_LEN && c->text[len] != '\0') {
        len++;
    }
    while (*a != '\0' && len + 1u < CALIB_TEXT_LEN) {
        c->text[len++] = *a++;
    }
}

static void text_u32(calib_t *c, uint32_t v)
{
    char d[11];
    uint32_t k = 0u;
    d[10] = '\0';
    do {
        d[9u - k] = (char)('0' + (int)(v % 10u));
        v /= 10u;
        k++;
    } while (v != 0u && k < 10u);
    text_add(c, &d[10u - k]);
}

/* depth in cm with two decimals of m: "1.23" */
static void text_m(calib_t *c, int32_t um)
{
    uint32_t cm;
    if (um < 0) {
        text_add(c, "-");
        um = -um;
    }
    cm = ((uint32_t)um + 5000u) / 10000u;
    text_u32(c, cm / 100u);
    text_add(c, ".");
    if (cm % 100u < 10u) {
        text_add(c, "0");
    }
    text_u32(c, cm % 100u);
}

static void text_begin(calib_t *c, uint8_t severity)
{
    text_clear(c);
    c->text_severity = severity;
    c->text_pending = true;
    text_add(c, "CAL: ");
}

/* ---- the procedure ------------------------------------------------------------------------- */
void calib_init(calib_t *c)
{
    uint8_t *p = (uint8_t *)c;
    uint32_t i;
    for (i = 0u; i < (uint32_t)sizeof(*c); ++i) {
        p[i] = 0u;
    }
}

bool calib_active(const calib_t *c)
{
    return c->active;
}

void calib_gcs_heartbeat(calib_t *c, uint32_t now_us)
{
    c->have_gcs_hb = true;
    c->t_gcs_hb_us = now_us;
}

static bool link_lost(const calib_t *c, uint32_t now_us)
{
    return !c->have_gcs_hb || (uint32_t)(now_us - c->t_gcs_hb_us) > (uint32_t)CAL_LINK_TIMEOUT_MS * MS_US;
}

const char *calib_end_name(calib_end_t why)
{
    switch (why) {
    case CALIB_END_DONE: return "done";
    case CALIB_END_TIME_CAP: return "time cap";
    case CALIB_END_SENSOR: return "sensor fault";
    case CALIB_END_LINK: return "lost link";
    case CALIB_END_COMMAND: return "abort command";
    case CALIB_END_ENVELOPE: return "envelope";
    case CALIB_END_RECOVERY: return "recovery timeout";
    case CALIB_END_DISARMED: return "disarmed";
    default: return "none";
    }
}

uint32_t calib_time_left_ms(const calib_t *c)
{
    uint32_t k, left = 0u;
    if (!c->active) {
        return 0u;
    }
    for (k = c->entry; k < (uint32_t)CAL_N_ENTRIES; ++k) {
        left += k_table[k].duration_ms;
    }
    left -= c->t_entry_us / MS_US < left ? c->t_entry_us / MS_US : left;
    return left;
}

calib_start_t calib_request_start(calib_t *c, bool armed, bool in_control, int32_t depth_um, uint32_t now_us)
{
    calib_start_t r = CALIB_START_OK;
    if (c->active) {
        r = CALIB_START_RUNNING;
    } else if (!armed) {
        r = CALIB_START_NOT_ARMED;
    } else if (!in_control) {
        r = CALIB_START_NOT_CONTROL;
    } else if (link_lost(c, now_us)) {
        r = CALIB_START_NO_LINK;
    } else if (depth_um < CAL_TRIGGER_LOW_UM || depth_um > CAL_TRIGGER_HIGH_UM) {
        r = CALIB_START_OUTSIDE;
    }
    if (r != CALIB_START_OK) {
        text_begin(c, 4u);
        text_add(c, "refused: ");
        switch (r) {
        case CALIB_START_RUNNING: text_add(c, "already running"); break;
        case CALIB_START_NOT_ARMED: text_add(c, "not armed"); break;
        case CALIB_START_NOT_CONTROL: text_add(c, "not in depth control"); break;
        case CALIB_START_NO_LINK: text_add(c, "no ground-station heartbeat"); break;
        default:
            text_add(c, "depth ");
            text_m(c, depth_um);
            text_add(c, " m outside ");
            text_m(c, CAL_TRIGGER_LOW_UM);
            text_add(c, "..");
            text_m(c, CAL_TRIGGER_HIGH_UM);
            text_add(c, " m");
            break;
        }
        return r;
    }
    {
        const bool hb = c->have_gcs_hb;
        const uint32_t t_hb = c->t_gcs_hb_us;
        const uint32_t runs = c->runs;
        calib_init(c);
        c->have_gcs_hb = hb;
        c->t_gcs_hb_us = t_hb;
        c->runs = runs + 1u;
    }
    c->active = true;
    c->q_dec = depth_um >= 0 ? (depth_um + CAL_REC_DEPTH_UM / 2) / CAL_REC_DEPTH_UM
                             : -((-depth_um + CAL_REC_DEPTH_UM / 2) / CAL_REC_DEPTH_UM);
    c->frame_base = c->q_dec;
    text_begin(c, 6u);
    text_add(c, "start, ");
    text_u32(c, (uint32_t)CAL_N_ENTRIES);
    text_add(c, " entries, ");
    text_u32(c, (calib_time_left_ms(c) + 500u) / 1000u);
    text_add(c, " s");
    return CALIB_START_OK;
}

void calib_request_abort(calib_t *c)
{
    if (c->active) {
        c->abort_requested = true;
    }
}

/* the run's last frame goes out whatever it holds (perhaps no sample): its ENDED flag tells the end */
static void flush_frame(calib_t *c)
{
    if (c->frame_n == 0u) {
        c->frame_seq = c->seq;
        c->frame_base = c->q_dec;
    }
    c->frame_ready = true;
}

static void finish(calib_t *c, calib_end_t why)
{
    const bool normal = why == CALIB_END_DONE || why == CALIB_END_TIME_CAP;
    const uint32_t entry = c->entry < (uint8_t)CAL_N_ENTRIES ? c->entry + 1u : (uint32_t)CAL_N_ENTRIES;
    const uint32_t left_s = (calib_time_left_ms(c) + 500u) / 1000u;
    c->active = false;
    c->reason = why;
    flush_frame(c);
    text_begin(c, normal ? 6u : 2u);
    text_add(c, normal && why == CALIB_END_DONE ? "done" : "abort: ");
    if (!(normal && why == CALIB_END_DONE)) {
        text_add(c, calib_end_name(why));
    }
    text_add(c, ", ");
    text_u32(c, entry);
    text_add(c, "/");
    text_u32(c, (uint32_t)CAL_N_ENTRIES);
    text_add(c, ", ");
    if (normal && why == CALIB_END_DONE) {
        text_u32(c, (c->t_total_us + 500000u) / 1000000u);
        text_add(c, " s, ");
        text_u32(c, c->recoveries);
        text_add(c, " recoveries");
    } else {
        text_u32(c, left_s);
        text_add(c, " s left");
    }
}

void calib_stop(calib_t *c, calib_end_t why)
{
    if (c->active) {
        finish(c, why);
    }
}

static int32_t clamp_i32(int32_t x, int32_t lo, int32_t hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

calib_out_t calib_step(calib_t *c, int32_t depth_um, uint32_t now_us, uint32_t period_us)
{
    calib_out_t out;
    calib_end_t why = CALIB_END_NONE;
    const calib_entry_t *e;
    bool holding;
    out.kind = CALIB_OUT_END;
    out.pwm_us = (uint16_t)APP_PWM_NEUTRAL_US;
    out.restart = true;
    /* back to the normal depth hold, at the current depth inside the trigger lines */
    out.setpoint_um = clamp_i32(depth_um, CAL_TRIGGER_LOW_UM, CAL_TRIGGER_HIGH_UM);
    if (!c->active) {
        return out;
    }
    /* 1. aborts, then the ends the clocks decided last period */
    if (link_lost(c, now_us)) {
        why = CALIB_END_LINK;
    } else if (c->abort_requested) {
        why = CALIB_END_COMMAND;
    } else if (depth_um < CAL_MIN_DEPTH_UM || depth_um > CAL_MAX_DEPTH_UM) {
        why = CALIB_END_ENVELOPE;
    } else if (c->recovering && c->t_rec_us > (uint32_t)CAL_RECOVERY_TIMEOUT_MS * MS_US) {
        why = CALIB_END_RECOVERY;
    } else if (c->end_pending != (uint8_t)CALIB_END_NONE) {
        why = (calib_end_t)c->end_pending;
    }
    if (why != CALIB_END_NONE) {
        finish(c, why);
        return out;
    }
    e = &k_table[c->entry];
    /* 2. a stair that takes the vehicle past a trigger line: a recovery (a hold at the centre) */
    if (!c->recovering && e->u_us != CAL_HOLD_US && (depth_um < CAL_TRIGGER_LOW_UM || depth_um > CAL_TRIGGER_HIGH_UM)) {
        c->recovering = true;
        c->t_rec_us = 0u;
        c->recoveries += 1u;
    }
    /* 3. back within the band: the interrupted entry again from its start */
    if (c->recovering && c->t_rec_us > 0u && depth_um - CAL_CENTRE_UM <= CAL_RECOVERY_BAND_UM &&
        CAL_CENTRE_UM - depth_um <= CAL_RECOVERY_BAND_UM) {
        c->recovering = false;
        c->t_entry_us = 0u;
    }
    /* 4. the output */
    holding = c->recovering || e->u_us == CAL_HOLD_US;
    if (holding) {
        out.kind = CALIB_OUT_HOLD;
        out.setpoint_um = CAL_CENTRE_UM;
        out.restart = !c->holding;
    } else {
        int32_t pwm = clamp_i32((int32_t)APP_PWM_NEUTRAL_US + e->u_us, (int32_t)APP_PWM_MIN_US, (int32_t)APP_PWM_MAX_US);
        out.kind = CALIB_OUT_PWM;
        out.pwm_us = (uint16_t)pwm;
        out.restart = false;
    }
    c->holding = holding;
    /* 5. the clocks: the entry's stands still during a recovery; the run's never does */
    if (c->recovering) {
        c->t_rec_us += period_us;
    } else {
        c->t_entry_us += period_us;
        if (c->t_entry_us + period_us / 2u >= e->duration_ms * MS_US) {
            c->t_entry_us = 0u;
            c->entry += 1u;
            if (c->entry >= (uint8_t)CAL_N_ENTRIES) {
                c->entry = (uint8_t)(CAL_N_ENTRIES - 1);
                c->t_entry_us = k_table[CAL_N_ENTRIES - 1].duration_ms * MS_US;
                c->end_pending = (uint8_t)CALIB_END_DONE;
            }
        }
    }
    c->t_total_us += period_us;
    if (c->end_pending == (uint8_t)CALIB_END_NONE && c->t_total_us + period_us / 2u >= (uint32_t)CAL_MAX_DURATION_MS * MS_US) {
        c->end_pending = (uint8_t)CALIB_END_TIME_CAP;
    }
    return out;
}

static int32_t div_round(int32_t a, int32_t b)
{
    return a >= 0 ? (a + b / 2) / b : -((-a + b / 2) / b);
}

void calib_record(calib_t *c, int32_t depth_um, uint16_t pwm_us)
{
    int32_t d, u;
    if (c->group_n == 0u) {
        c->group_depth_um = depth_um;
        c->group_pwm_sum = 0;
    }
    c->group_pwm_sum += (int32_t)pwm_us;
    c->group_n += 1u;
    if (c->group_n < CAL_REC_DECIM) {
        return;
    }
    c->group_n = 0u;
    if (c->frame_ready) {   /* the telemetry has not taken the last frame: it is lost, the seq shows it */
        c->frame_ready = false;
        c->frame_n = 0u;
    }
    if (c->frame_n == 0u) {
        c->frame_seq = c->seq;
        c->frame_base = c->q_dec;
    }
    d = clamp_i32(div_round(c->group_depth_um, CAL_REC_DEPTH_UM) - c->q_dec, -DEPTH_HALF, DEPTH_HALF - 1);
    c->q_dec += d;
    u = clamp_i32(div_round(c->group_pwm_sum, (int32_t)CAL_REC_DECIM), 0, (1 << CAL_REC_PWM_BITS) - 1);
    c->frame_words[c->frame_n++] = ((uint32_t)(d + DEPTH_HALF) << CAL_REC_PWM_BITS) | (uint32_t)u;
    c->seq += 1u;
    c->frame_entry = c->entry;
    c->frame_flags = c->recovering ? 1u : 0u;
    if (c->frame_n >= CAL_REC_PER_FRAME) {
        c->frame_ready = true;
    }
}

bool calib_take_frame(calib_t *c, float data[58])
{
    uint32_t i;
    if (!c->frame_ready) {
        return false;
    }
    for (i = 0u; i < 58u; ++i) {
        data[i] = 0.0f;
    }
    data[0] = (float)c->frame_seq;
    data[1] = (float)c->frame_n;
    data[2] = (float)c->frame_base;
    data[3] = (float)((uint32_t)c->frame_entry + CAL_REC_STATE_FLAGS * (c->frame_flags | (c->active ? 0u : 2u)));
    data[4] = (float)(APP_PERIOD_US * CAL_REC_DECIM);
    for (i = 0u; i < c->frame_n; ++i) {
        data[CAL_REC_HEADER + i] = (float)c->frame_words[i];
    }
    c->frame_ready = false;
    c->frame_n = 0u;
    return true;
}

bool calib_take_text(calib_t *c, char text[CALIB_TEXT_LEN], uint8_t *severity)
{
    uint32_t i;
    if (!c->text_pending) {
        return false;
    }
    for (i = 0u; i < CALIB_TEXT_LEN; ++i) {
        text[i] = c->text[i];
    }
    *severity = c->text_severity;
    c->text_pending = false;
    return true;
}
