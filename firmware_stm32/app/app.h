/*
 * app.h - the portable depth-control application: one superloop pass at a time.
 *
 * Sensor state machine -> depth -> controller -> PWM -> telemetry hook, with the boot
 * arming sequence and the sensor-fault failsafe. Knows no registers: it reaches the
 * hardware through abc_hal.h only, so the same code runs on the STM32F429 and, through
 * the host port, on the PC against the simulated plant.
 */
#ifndef APP_H
#define APP_H

#include <stdbool.h>
#include <stdint.h>

#include "abc_app_config.h"
#include "abc_controller.h"
#include "calib.h"
#include "ms5837.h"

typedef enum {
    APP_MODE_ARMING = 0,  /* neutral PWM; waiting for the ESC arming time and a valid PROM */
    APP_MODE_CONTROL = 1, /* depth control running */
    APP_MODE_FAULT = 2    /* sensor fault: neutral PWM, sensor being reset */
} app_mode_t;

/* app_t.fault_flags (sticky until cleared by the telemetry layer) and app_t.fault_now */
#define APP_FAULT_SENSOR_BUS     (1u << 0)  /* NACK / timeout / bus error from the sensor */
#define APP_FAULT_SENSOR_CRC     (1u << 1)  /* PROM CRC4 mismatch */
#define APP_FAULT_SENSOR_READING (1u << 2)  /* ADC read 0 or 0xFFFFFF, or stuck readings */
#define APP_FAULT_DEPTH_RANGE    (1u << 3)  /* depth outside the plausible range */
#define APP_FAULT_SAMPLE_TIMEOUT (1u << 4)  /* no new sample for APP_SAMPLE_TIMEOUT_US */
#define APP_FAULT_HAL            (1u << 5)  /* the port reported a degraded start */
#define APP_FAULT_SENSOR_GATE    (1u << 6)  /* APP_GATE_MAX_REJECTS implausible samples in a row */
#define APP_FAULT_PROM_ZERO      (1u << 7)  /* PROM refused: a calibration coefficient is 0 */
#define APP_FAULT_PROM_REPEATED  (1u << 8)  /* PROM refused: C1..C6 all equal (a bus repeating a word) */
#define APP_FAULT_PROM_PRODUCT   (1u << 9)  /* PROM refused: product type is not the profile's model */

/* The sample gate (docs/firmware.md, "The sample gate"): an alpha-beta predictor of depth over the
 * accepted samples; a sample farther from the prediction than physics and noise allow is replaced
 * by the prediction and counted. Integer um, um/s, us. */
typedef struct {
    bool init;                 /* false until the first sample after boot or a fault */
    int32_t z_um;              /* depth estimate at t_us */
    int32_t v_um_s;            /* velocity estimate, |v| <= APP_GATE_MAX_SPEED_UM_S */
    uint32_t t_us;             /* time of the last accepted sample */
    int32_t last_innov_um;     /* sample - prediction of the last sample judged */
    int32_t last_band_um;      /* the band it was judged against */
    uint16_t run;              /* rejected samples in a row */
    uint32_t rejected;         /* rejected samples since boot */
    uint32_t accepted;         /* accepted samples since boot */
} app_gate_t;
typedef struct app app_t;

/* Called after every control period with the application state (telemetry); may be NULL. */
typedef void (*app_hook_t)(const app_t *app, void *ctx);

struct app {
    app_mode_t mode;
    uint32_t t_boot_us;        /* abc_hal_micros() at app_init */
    uint32_t t_next_ctl_us;    /* next control instant */
    uint32_t t_last_sample_us; /* when the last good sample arrived */
    bool armed_time;           /* the ESC arming time has passed */
    bool armed;                /* control allowed (set by the telemetry layer; true by default) */
    bool depth_hold;           /* the selected mode: depth hold (ALT_HOLD), else thruster neutral (MANUAL) */
    uint32_t t_pass_us;        /* abc_hal_micros() at the start of this pass (SYS_STATUS load) */
    bool have_sample;          /* a good sample is waiting for the next control period */
    ms5837_dev_t sensor;
    abc_state_t ctl;
    int32_t depth_um;          /* last good depth, µm, positive down */
    int32_t pressure_pa;
    int32_t temp_centi_c;
    int32_t setpoint_um;
    uint16_t pwm_us;           /* what the port outputs */
    uint32_t fault_flags;      /* sticky */
    uint32_t fault_now;        /* this pass */
    uint32_t faults;           /* fault events */
    uint32_t control_steps;    /* controller steps run */
    uint32_t passes;
    app_gate_t gate;
    bool bus_trouble;          /* a bus error (retried or not) since the last control step */
    uint16_t bus_fail_run;     /* control periods in a row without a sample because of bus errors */
    uint16_t bus_giveup_run;   /* driver faults on the bus in a row without a sample in between */
    uint32_t bus_failed_periods; /* such periods since boot */
    uint32_t bus_giveups;      /* driver bus faults (retries exhausted) since boot */
    calib_t cal;               /* the calibration procedure (calib.h); started by the telemetry */
    app_hook_t hook;
    void *hook_ctx;
};

/* Initialise (call after abc_hal_init): neutral PWM, sensor reset started, controller reset. */
void app_init(app_t *app);

/* One superloop pass: poll the sensor, run the controller when its period is due, write the
 * PWM, call the hook, refresh the watchdog. Never blocks. */
void app_step(app_t *app);

/* New depth set-point in µm (positive down), clamped to the controller's range. */
void app_set_setpoint(app_t *app, int32_t setpoint_um);

#endif /* APP_H */
