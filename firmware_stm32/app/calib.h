/*
 * calib.h - the thruster/vehicle calibration procedure (issue 16), portable: no HAL, no registers.
 *
 * Plays the generated table (abc_calib.h, from codegen/calibration.py) one control period at a
 * time: open-loop PWM stairs and depth holds at the envelope's centre, with the envelope rules
 * (recovery holds, aborts) of docs/calibration.md "The interface the firmware procedure
 * implements". The application (app.c) calls calib_step() every control period while it runs
 * and applies what it returns; the telemetry (telemetry.c) starts and aborts it, feeds it the
 * ground station's heartbeats and sends its record (DEBUG_FLOAT_ARRAY "CALREC") and its texts.
 */
#ifndef CALIB_H
#define CALIB_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "abc_calib.h"

typedef struct {
    uint32_t duration_ms;
    int32_t u_us;              /* about neutral, or CAL_HOLD_US: a depth hold at CAL_CENTRE_UM */
} calib_entry_t;

/* why a run ended (calib_t.reason); CALIB_END_DONE and CALIB_END_TIME_CAP are normal ends */
typedef enum {
    CALIB_END_NONE = 0,
    CALIB_END_DONE,          /* the last entry was played */
    CALIB_END_TIME_CAP,      /* CAL_MAX_DURATION_MS in all, recoveries included */
    CALIB_END_SENSOR,        /* the firmware's sensor fault (the failsafe takes over) */
    CALIB_END_LINK,          /* no ground-station HEARTBEAT for CAL_LINK_TIMEOUT_MS */
    CALIB_END_COMMAND,       /* the abort command */
    CALIB_END_ENVELOPE,      /* the depth left [CAL_MIN_DEPTH_UM, CAL_MAX_DEPTH_UM] */
    CALIB_END_RECOVERY,      /* a recovery lasted more than CAL_RECOVERY_TIMEOUT_MS */
    CALIB_END_DISARMED,      /* disarmed while it ran */
    CALIB_END_N
} calib_end_t;

/* why a start was refused (calib_request_start) */
typedef enum {
    CALIB_START_OK = 0,
    CALIB_START_NOT_ARMED,
    CALIB_START_NOT_CONTROL, /* not in depth control (arming, or the sensor failsafe) */
    CALIB_START_OUTSIDE,     /* the depth is outside [CAL_TRIGGER_LOW_UM, CAL_TRIGGER_HIGH_UM] */
    CALIB_START_NO_LINK,     /* no ground-station HEARTBEAT within CAL_LINK_TIMEOUT_MS */
    CALIB_START_RUNNING      /* already running */
} calib_start_t;

/* what the application does this control period */
typedef enum {
    CALIB_OUT_PWM = 0,       /* open loop: pwm_us (already inside the band) */
    CALIB_OUT_HOLD,          /* the controller, set-point setpoint_um; restart: its filters restart here */
    CALIB_OUT_END            /* the run ended: neutral now, then the normal depth hold at setpoint_um */
} calib_out_kind_t;

typedef struct {
    calib_out_kind_t kind;
    uint16_t pwm_us;
    int32_t setpoint_um;
    bool restart;
} calib_out_t;

#define CALIB_TEXT_LEN 50u  /* STATUSTEXT text */

typedef struct {
    bool active;
    bool recovering;
    bool holding;              /* the last period was a hold (a new hold restarts the filters) */
    uint8_t end_pending;       /* calib_end_t to end with at the next period (the clocks ran out) */
    bool abort_requested;
    uint8_t entry;             /* the table entry playing */
    uint32_t t_entry_us;       /* time played of it (stands still during a recovery) */
    uint32_t t_total_us;       /* since the start, recoveries included */
    uint32_t t_rec_us;         /* of the recovery running */
    bool have_gcs_hb;
    uint32_t t_gcs_hb_us;      /* abc_hal_micros() of the last ground-station HEARTBEAT */
    calib_end_t reason;        /* of the last run */
    uint32_t runs;             /* runs started since boot */
    uint32_t recoveries;       /* of this run */
    /* the record (docs/calibration.md, "The record down the link") */
    uint32_t seq;              /* samples since the start */
    int32_t q_dec;             /* the decoder's depth after the last sample, CAL_REC_DEPTH_UM units */
    int32_t frame_base;        /* q_dec before the frame's first sample */
    uint32_t frame_seq;        /* seq of the frame's first sample */
    uint32_t frame_n;
    uint32_t frame_words[CAL_REC_PER_FRAME];
    uint8_t frame_entry, frame_flags;
    bool frame_ready;          /* a full (or last) frame waits for the telemetry */
    int32_t group_depth_um;    /* the decimation group's first depth */
    int32_t group_pwm_sum;     /* and its PWM sum */
    uint32_t group_n;
    /* texts for the ground station (start, refusal, end), one waiting at a time, newest wins */
    char text[CALIB_TEXT_LEN];
    uint8_t text_severity;     /* MAV_SEVERITY_*: 2 critical, 4 warning, 6 info */
    bool text_pending;
} calib_t;

void calib_init(calib_t *c);

/* true while the procedure runs (the heartbeat may report it as a mode) */
bool calib_active(const calib_t *c);

/* A ground-station HEARTBEAT arrived (after the uplink policy) at now_us. */
void calib_gcs_heartbeat(calib_t *c, uint32_t now_us);

/* The start command: refused (and a reason text queued) unless armed, in depth control, with a
 * recent ground-station heartbeat and the depth inside the trigger lines. */
calib_start_t calib_request_start(calib_t *c, bool armed, bool in_control, int32_t depth_um, uint32_t now_us);

/* The abort command (nothing to do when idle). */
void calib_request_abort(calib_t *c);

/* The firmware's sensor fault, or a disarm: end now (the caller has put the thruster at neutral). */
void calib_stop(calib_t *c, calib_end_t why);

/* One control period while active: the abort rules, the envelope, the table. period_us: the
 * control period (the table's clocks advance by it). */
calib_out_t calib_step(calib_t *c, int32_t depth_um, uint32_t now_us, uint32_t period_us);

/* The sample of this period for the record: the depth the controller received and the PWM output. */
void calib_record(calib_t *c, int32_t depth_um, uint16_t pwm_us);

/* A record frame to send: data[0..CAL_REC_HEADER + n) of the DEBUG_FLOAT_ARRAY; returns false if
 * none is ready. */
bool calib_take_frame(calib_t *c, float data[58]);

/* A text to send as STATUSTEXT; returns false if none waits. */
bool calib_take_text(calib_t *c, char text[CALIB_TEXT_LEN], uint8_t *severity);

/* The table's time still to play from the current entry, ms (recoveries not counted). */
uint32_t calib_time_left_ms(const calib_t *c);

/* The reason's name ("done", "lost link", "envelope", ...). */
const char *calib_end_name(calib_end_t why);

#endif /* CALIB_H */
