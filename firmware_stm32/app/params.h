/*
 * params.h - the firmware's parameters: a table of values a ground station reads and sets with the
 * MAVLink parameter protocol, kept in flash (param_store.c) and applied at once (docs/telemetry.md,
 * "Parameters").
 *
 * Index 0 .. APP_PARAM_N-1: the application's (codegen/contract.py PARAMS, rendered into
 * abc_app_config.h: name, range, the profile's value); APP_PARAM_N .. PARAMS_COUNT-1: the
 * controller's tunable gains (the generated abc_tunables[] of abc_controller.h, through
 * abc_tunable_set/abc_tunable_get), when the controller has them. The application reads its
 * runtime values through APP_RT(field) (the fields of APP_PARAM_FIELDS, already converted to the
 * firmware's units).
 */
#ifndef PARAMS_H
#define PARAMS_H

#include <stdint.h>

#include "abc_app_config.h"
#include "abc_controller.h"

#ifdef ABC_N_TUNABLE
#define PARAMS_N_TUNABLE ABC_N_TUNABLE
#else
#define PARAMS_N_TUNABLE 0   /* a controller without the tunable-gains API */
#endif
#define PARAMS_COUNT (APP_PARAM_N + PARAMS_N_TUNABLE)

#define PARAMS_RT_FIELD(ix, field, ctype, scale, conv) ctype field;
typedef struct {
    APP_PARAM_FIELDS(PARAMS_RT_FIELD)
} app_rt_t;
#undef PARAMS_RT_FIELD

extern app_rt_t g_app_rt;
#define APP_RT(field) (g_app_rt.field)

/* Where the values at boot came from (params_boot) */
typedef enum params_origin {
    PARAMS_FROM_PROFILE = 0,  /* nothing stored */
    PARAMS_FROM_FLASH,        /* the newest complete record */
    PARAMS_FALLBACK_CRC,      /* records, none good: the profile's values */
    PARAMS_FALLBACK_LAYOUT    /* stored by a firmware with another parameter set: the profile's values */
} params_origin_t;

/* At boot, before app_init: the profile's values, then the newest good record in flash over them;
 * fills g_app_rt. */
params_origin_t params_boot(void);

/* After every abc_init (app_init calls it): the stored tunable gains into the controller. */
void params_apply_controller(abc_state_t *ctl);

/* Write coalescing (docs/telemetry.md, "Parameter storage"): a change is in force at once; its record is
 * written at once when no record was written in the last PARAMS_WRITE_MIN_S, else the changed values wait in
 * RAM (dirty) and one record holds them all when the window ends, or when the thruster goes idle (disarm,
 * MANUAL, failsafe) once the last record is PARAMS_WRITE_IDLE_MIN_MS old. A power cut inside the window loses
 * the values held (the previous ones come back). The signing floor's records are not held. */
#define PARAMS_WRITE_MIN_S 10u
#define PARAMS_WRITE_IDLE_MIN_MS 1000u

/* Set parameter idx to value: 0 accepted (applied at once, stored in flash as above), -1 refused (out of its
 * range, not finite, -0.0 or subnormal, not whole where it must be, breaking an order pair; nothing changes). */
int params_set(abc_state_t *ctl, uint32_t idx, float value, int may_erase);

/* 0 when params_set would take value for idx (an application parameter; a gain: its box only), -1 when not;
 * nothing changes. */
int params_check(uint32_t idx, float value);

/* The value in force of parameter idx (a tunable gain: as the controller has it). */
float params_get(const abc_state_t *ctl, uint32_t idx);

/* The MAVLink param_id of idx (at most 16 characters, NUL-terminated here), or 0. */
const char *params_name(uint32_t idx);

/* Index of the parameter called id (param_id, 16 chars, not necessarily NUL-terminated), or -1. */
int32_t params_find(const char *id);

/* A record not written yet: values held by the write window (written once it ends, or at the thruster's idle
 * edge), a record that needed an erase while the thruster was running (written now if may_erase), or whose
 * erase is still running (polled; written once it is over). Once a superloop pass, may_erase: the thruster is
 * idle (gcs_thruster_idle). */
void params_flush(int may_erase);

#ifdef ABC_SIGNING
/* The signing-timestamp floor (docs/telemetry.md, "Signing"): the value stored in the newest record loaded at
 * boot or given to params_sign_store since (0: none). Each record of a signed build carries it. */
uint64_t params_sign_ts(void);

/* Store ts as the floor in a new record (with the values in force): 0 written, 1 waits for an erase
 * (params_flush writes it, with the newest floor given), < 0 flash error. */
int params_sign_store(uint64_t ts, int may_erase);
#endif

/* flash writes, erases, errors; 1 while a record waits for its erase; where the boot's values came from; the
 * newest record's sequence number; accepted changes the write window held for a later record; 1 while changed
 * values wait for their record */
uint32_t params_stat(int what);
enum params_stat_id { PARAMS_STAT_WRITES = 0, PARAMS_STAT_ERASES, PARAMS_STAT_ERRORS, PARAMS_STAT_PENDING,
                      PARAMS_STAT_ORIGIN, PARAMS_STAT_SEQ, PARAMS_STAT_COALESCED, PARAMS_STAT_DIRTY };

#endif /* PARAMS_H */
