/*
 * telemetry.h - MAVLink 2 telemetry and uplink over the UART (abc_hal.h), portable.
 *
 * Sent: HEARTBEAT, SYS_STATUS and VFR_HUD at 1 Hz (gcs.c); per telemetry period (parameter
 * TELEM_RATE_HZ) the controller state as DEBUG_FLOAT_ARRAY "ABCSTATE", or "PIDSTATE" for the PID:
 * the array names the law (docs/telemetry.md has the layouts), and every APP_DETAIL_DIV-th period
 * SCALED_PRESSURE and SERVO_OUTPUT_RAW; STATUSTEXT on faults and mode changes (a budget of
 * them); PARAM_VALUE paced to what the rest leaves (param_proto.c). Received: commands
 * (COMMAND_LONG, COMMAND_INT, SET_MODE; gcs.c), SET_POSITION_TARGET_LOCAL_NED (z = depth), the
 * parameter protocol, MISSION_REQUEST_LIST, PING, TIMESYNC.
 * The MAVLink C library is generated at build time by pymavlink's mavgen.
 *
 * The uplink is closed (docs/telemetry.md, "Uplink policy"): commands count only from the
 * profile's ground-station system ids ([telemetry] gcs_system_ids, APP_GCS_SYSIDS), only as
 * MAVLink 2, and, when a key is built in (ABC_SIGNING with the generated abc_signing_key.h),
 * only signed with it and newer than the last accepted of their stream (the library's
 * mavlink_signing_t); every frame the vehicle sends is then signed. A retried command (same
 * sender and content, COMMAND_LONG confirmation > 0; a set-point with the same time_boot_ms)
 * is acknowledged again with the first answer but not applied twice.
 */
#ifndef TELEMETRY_H
#define TELEMETRY_H

#include <stdint.h>

#include "abc_law.h"
#include "app.h"

/* TELEM_STATE_N, TELEM_STATE_NAME, TELEM_IX_*: the law's array (abc_law.h, generated from codegen/contract.py) */

typedef struct {
    uint32_t t_next_us;      /* next state/pressure/PWM frames */
    uint32_t t_next_hb_us;   /* next HEARTBEAT */
    uint32_t t_next_text_us; /* STATUSTEXT rate limit */
    uint32_t t_next_counts_us; /* next look at the robustness counters */
    uint32_t rep_rejected, rep_retries, rep_failed; /* the counters as last reported */
    uint32_t boot_notes;     /* ABC_HAL_FLAG_* of this boot still to be told (STATUSTEXT) */
    uint32_t boot_watchdog_resets;
    uint32_t last_mode;
    uint32_t last_faults;
    uint32_t hb_faults;      /* fault flags at the last HEARTBEAT */
    uint32_t frames_sent;
    uint32_t bytes_dropped;  /* the UART could not take them */
    uint32_t rx_frames;      /* good frames received */
    uint32_t rx_refused;     /* commands refused (out of range, malformed, unsupported) */
    uint32_t acks_sent;
    /* commands refused before they were looked at, by reason (no ack is sent for these) */
    uint32_t rx_not_gcs;       /* from a system id that is not a ground station of the profile */
    uint32_t rx_mavlink1;      /* MAVLink 1 frames */
    uint32_t rx_unsigned;      /* unsigned, while a key is built in */
    uint32_t rx_bad_signature; /* signed with another key (or damaged after the CRC) */
    uint32_t rx_replayed;      /* timestamp not newer than the last accepted of its stream */
    uint32_t rx_stale;         /* a new stream over TELEM_SIGN_STALE_MAX_S behind our clock */
    uint32_t rx_signed_no_key; /* signed, but no key is built in to check it */
    uint32_t rx_future;        /* a timestamp too far ahead of the vehicle's clock (TELEM_SIGN_AHEAD_MAX_S) */
    uint32_t rx_oversize;      /* a payload longer than its message's, or a message id the vehicle does not parse */
    uint32_t rx_before_floor;  /* signed at or below the timestamp floor stored before this boot (a replay) */
    uint32_t sign_saves;       /* the signing-timestamp floor given to the parameter store */
    uint32_t rx_duplicates;    /* retries of the last command: acked again, not applied again */
    uint32_t cmds_applied;     /* commands acted on (accepted or refused on their content) */
    uint32_t t_sign_us;        /* time of the last signing-clock update */
    uint32_t t_rx_us;          /* time of the last uplink bytes */
    uint32_t t_text_refill_us; /* the STATUSTEXT bucket's last refill */
    uint32_t text_tokens;      /* STATUSTEXTs that may go now (at most APP_TEXT_BURST) */
    uint32_t detail_n;         /* telemetry periods, for the raw values' divider (APP_DETAIL_DIV) */
    uint32_t busy_us;          /* busy time of the passes since the last SYS_STATUS */
    uint32_t t_load_us;        /* time of the last SYS_STATUS */
    char note[50];             /* a STATUSTEXT waiting for its slot (telem_note) */
    uint8_t note_severity, note_pending;
    uint8_t started;
} telem_t;

/* telem_count() ids: the counters above, for the host port and the tests */
enum telem_count_id {
    TELEM_COUNT_RX_NOT_GCS = 0, TELEM_COUNT_RX_MAVLINK1, TELEM_COUNT_RX_UNSIGNED, TELEM_COUNT_RX_BAD_SIGNATURE,
    TELEM_COUNT_RX_REPLAYED, TELEM_COUNT_RX_STALE, TELEM_COUNT_RX_SIGNED_NO_KEY, TELEM_COUNT_RX_DUPLICATES,
    TELEM_COUNT_CMDS_APPLIED, TELEM_COUNT_SIGNING, TELEM_COUNT_SIGN_TIMESTAMP_LO, TELEM_COUNT_SIGN_TIMESTAMP_HI,
    TELEM_COUNT_RX_FUTURE, TELEM_COUNT_RX_OVERSIZE, TELEM_COUNT_RX_BEFORE_FLOOR, TELEM_COUNT_SIGN_SAVES,
    TELEM_COUNT_SIGN_FLOOR_LO, TELEM_COUNT_SIGN_FLOOR_HI
};

/* The signing clock's windows (docs/telemetry.md, "Signing"): once a ground-station frame has set the clock, a
 * frame more than TELEM_SIGN_AHEAD_MAX_S ahead of it is refused (RX_FUTURE); a new stream more than
 * TELEM_SIGN_STALE_MAX_S behind it is refused (RX_STALE). The first is below the second, so that a ground station
 * joining after one frame jumped the clock as far as allowed is still taken. */
#define TELEM_SIGN_AHEAD_MAX_S 30u
#define TELEM_SIGN_STALE_MAX_S 60u
/* The timestamp floor (a replay after a reboot): the signing clock is stored in the parameter flash when an
 * accepted ground-station frame finds it moved more than TELEM_SIGN_SAVE_S since the last store (before the
 * frame is acted on); at boot every frame at or below the stored value + TELEM_SIGN_SAVE_S is refused
 * (RX_BEFORE_FLOOR) and the clock starts there. */
#define TELEM_SIGN_SAVE_S 60u

/* Reset the telemetry state (call after app_init). */
void telem_init(telem_t *t);

/* Read and act on received bytes, then send whatever is due; never blocks. Call every pass. */
void telem_poll(telem_t *t, app_t *app);

/* A counter of the telem_t last given to telem_init (TELEM_COUNT_*); TELEM_COUNT_SIGNING is 1
 * when a key is built in; the signing timestamp (10 us units since 2015) as two 32-bit halves. */
uint32_t telem_count(int what);

/* The law's state array values, in their documented order (also used by the tests). */
void telem_state_values(const app_t *app, float out[TELEM_STATE_N]);

#endif /* TELEMETRY_H */
