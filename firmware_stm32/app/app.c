/*
 * app.c - the portable superloop. No register access: abc_hal.h only.
 */
#include "app.h"

#include "abc_hal.h"
#include "params.h"

/* The controller's neutral (abc_config.h) and the firmware's (abc_app_config.h) are rendered
 * from the one profile value; a header pair from two profiles stops the build. */
typedef char app_neutral_matches_controller[(ABC_PWM_NEUTRAL == APP_PWM_NEUTRAL_US) ? 1 : -1];

static uint16_t pwm_neutral(void)
{
    return (uint16_t)APP_PWM_NEUTRAL_US;
}

/* (now - since) >= period in wrapping unsigned time; a function, so a profile whose period is 0
 * (arming_s = 0) compiles without an always-true comparison under -Wextra -Werror. */
static int elapsed(uint32_t now, uint32_t since, uint32_t period)
{
    return (uint32_t)(now - since) >= period;
}

static void output(app_t *app, uint16_t us)
{
    app->pwm_us = abc_hal_pwm_write_us(us);
}

static uint32_t prom_fault_bit(ms5837_prom_check_t why)
{
    switch (why) {
    case MS5837_PROM_ZERO_COEFF:
        return APP_FAULT_PROM_ZERO;
    case MS5837_PROM_REPEATED:
        return APP_FAULT_PROM_REPEATED;
    case MS5837_PROM_PRODUCT:
        return APP_FAULT_PROM_PRODUCT;
    default:
        return APP_FAULT_SENSOR_CRC;   /* CRC4 mismatch, blank PROM */
    }
}

static bool is_bus_error(ms5837_err_t err)
{
    return err == MS5837_ERR_NACK || err == MS5837_ERR_TIMEOUT || err == MS5837_ERR_BUS;
}

static uint32_t fault_bit(const app_t *app, ms5837_err_t err)
{
    switch (err) {
    case MS5837_ERR_CRC:
        return prom_fault_bit(app->sensor.prom_check);
    case MS5837_ERR_ZERO_READING:
    case MS5837_ERR_ONES_READING:
    case MS5837_ERR_STUCK:
        return APP_FAULT_SENSOR_READING;
    default:
        return APP_FAULT_SENSOR_BUS;
    }
}

/* Enter the failsafe: neutral now, flag it, and make the next good sample restart the
 * controller's filters from the measurement (adaptive estimates kept: no kick on resume). */
static void fail(app_t *app, uint32_t bits)
{
    app->fault_now |= bits;
    app->fault_flags |= bits;
    if (app->mode != APP_MODE_FAULT) {
        app->faults += 1u;
    }
    if (app->mode == APP_MODE_CONTROL) {
        app->mode = APP_MODE_FAULT;
    }
    app->have_sample = false;
    app->ctl.started = 0;
    app->gate.init = false;     /* the gate starts again at the first sample after the fault */
    app->gate.run = 0u;
    app->bus_fail_run = 0u;
    output(app, pwm_neutral());
    calib_stop(&app->cal, CALIB_END_SENSOR);   /* a calibration ends: neutral and the failsafe */
}

void app_init(app_t *app)
{
    uint8_t *p = (uint8_t *)app;
    uint32_t i;
    abc_hal_status_t hs;
    for (i = 0u; i < (uint32_t)sizeof(*app); ++i) {
        p[i] = 0u;
    }
    app->mode = APP_MODE_ARMING;
    app->armed = APP_START_ARMED != 0;
    app->depth_hold = true;
    app->t_boot_us = abc_hal_micros();
    app->t_next_ctl_us = app->t_boot_us;
    app->setpoint_um = APP_SETPOINT_UM;
    abc_init(&app->ctl);
    calib_init(&app->cal);
    params_apply_controller(&app->ctl);   /* the stored tunable gains (params.c) */
    (void)ms5837_init(&app->sensor, abc_hal_i2c_bus(), (ms5837_variant_t)APP_SENSOR_VARIANT,
                      (ms5837_osr_t)APP_SENSOR_OSR);
    app->sensor.retry_limit = (uint8_t)APP_BUS_RETRIES;
    app->sensor.check_product = true;
    abc_hal_status(&hs);
    if ((hs.flags & ABC_HAL_FLAG_INIT_ERROR) != 0u) {
        app->fault_flags |= APP_FAULT_HAL;
    }
    output(app, pwm_neutral());
}

void app_set_setpoint(app_t *app, int32_t setpoint_um)
{
    app->setpoint_um = setpoint_um < ABC_Z_LO ? ABC_Z_LO : (setpoint_um > ABC_Z_HI ? ABC_Z_HI : setpoint_um);
}

static int32_t sat_i32(int64_t x)
{
    return x > (int64_t)INT32_MAX ? INT32_MAX : (x < (int64_t)INT32_MIN ? INT32_MIN : (int32_t)x);
}

/* The gate's band, um, for a sample dt_us after the last accepted one: GATE_K_NOISE noise
 * deviations, plus what the largest real acceleration can add to the prediction over dt
 * (a dt^2 / 2 of motion, and the alpha-beta predictor's lag a dt^2 / beta = 4 a dt^2). */
#define GATE_K_NOISE 6
#define GATE_DT_MAX_US 1000000u
static int32_t gate_band_um(uint32_t dt_us)
{
    const int64_t dt = (int64_t)dt_us;
    const int64_t accel = (int64_t)APP_RT(gate_max_accel_um_s2) * dt / 1000000 * dt / 1000000;  /* a dt^2, um */
    return sat_i32((int64_t)GATE_K_NOISE * (int64_t)APP_RT(gate_noise_um) + (accel * 9) / 2);
}

/* Judge one depth sample; returns the depth to use (the sample, or the prediction if the sample
 * cannot be real). Alpha-beta update with alpha = 1/2, beta = 1/4 on accepted samples. */
static int32_t gate_sample(app_t *app, int32_t depth_um, uint32_t now, bool *accepted)
{
    app_gate_t *g = &app->gate;
    uint32_t dt_us;
    int64_t pred, r, v;
    int32_t band;

    if (!g->init) {
        g->init = true;
        g->z_um = depth_um;
        g->v_um_s = 0;
        g->t_us = now;
        g->run = 0u;
        g->last_innov_um = 0;
        g->last_band_um = 0;
        g->accepted += 1u;
        *accepted = true;
        return depth_um;
    }
    dt_us = (uint32_t)(now - g->t_us);
    if (dt_us > GATE_DT_MAX_US) {
        dt_us = GATE_DT_MAX_US;
    }
    pred = (int64_t)g->z_um + (int64_t)g->v_um_s * (int64_t)dt_us / 1000000;
    r = (int64_t)depth_um - pred;
    band = gate_band_um(dt_us);
    g->last_innov_um = sat_i32(r);
    g->last_band_um = band;
    if (r > (int64_t)band || r < -(int64_t)band) {
        g->rejected += 1u;
        if (g->run != UINT16_MAX) {
            g->run += 1u;
        }
        *accepted = false;
        return sat_i32(pred);
    }
    g->z_um = sat_i32(pred + r / 2);
    v = (int64_t)g->v_um_s + (dt_us > 0u ? r * 1000000 / 4 / (int64_t)dt_us : 0);
    if (v > (int64_t)APP_RT(gate_max_speed_um_s)) {
        v = (int64_t)APP_RT(gate_max_speed_um_s);
    } else if (v < -(int64_t)APP_RT(gate_max_speed_um_s)) {
        v = -(int64_t)APP_RT(gate_max_speed_um_s);
    }
    g->v_um_s = (int32_t)v;
    g->t_us = now;
    g->run = 0u;
    g->accepted += 1u;
    *accepted = true;
    return depth_um;
}

static void poll_sensor(app_t *app, uint32_t now)
{
    const uint32_t retries_before = app->sensor.bus_retries;
    ms5837_err_t r = ms5837_poll(&app->sensor, now);
    ms5837_result_t res;
    if (app->sensor.bus_retries != retries_before) {
        app->bus_trouble = true;
    }
    if (r < 0) {
        if (is_bus_error(r)) {
            app->bus_trouble = true;
            app->bus_giveups += 1u;
            if (app->bus_giveup_run != UINT16_MAX) {
                app->bus_giveup_run += 1u;
            }
            /* retries exhausted: the driver resets the sensor (the datasheet's recovery) while the
             * controller holds the last sample; the failsafe trips when that recovery fails too, or
             * when APP_BUS_FAIL_PERIODS control periods in a row get no sample (app_step) */
            if (app->mode == APP_MODE_CONTROL && app->bus_giveup_run < 2u) {
                return;
            }
        }
        fail(app, fault_bit(app, r));
        return;
    }
    if (r == MS5837_SAMPLE && ms5837_take_sample(&app->sensor, &res)) {
        int32_t depth = ms5837_depth_um(res.pressure_pa, APP_SURFACE_PA, (uint16_t)APP_FLUID_DENSITY);
        const bool in_range = depth >= APP_DEPTH_MIN_UM && depth <= APP_DEPTH_MAX_UM;
        bool accepted = false;
        app->bus_giveup_run = 0u;
        if (!in_range && !app->gate.init) {
            fail(app, APP_FAULT_DEPTH_RANGE);   /* no reference to judge it by: as before the gate */
            return;
        }
        if (in_range) {
            depth = gate_sample(app, depth, now, &accepted);
        } else {                                 /* impossible whatever the gate says: rejected */
            app->gate.rejected += 1u;
            if (app->gate.run != UINT16_MAX) {
                app->gate.run += 1u;
            }
            depth = app->depth_um;
        }
        if (!accepted && app->gate.run >= APP_RT(gate_max_rejects)) {
            fail(app, in_range ? APP_FAULT_SENSOR_GATE : APP_FAULT_DEPTH_RANGE);
            return;
        }
        app->depth_um = depth;
        if (accepted) {
            app->pressure_pa = res.pressure_pa;
            app->temp_centi_c = res.temp_centi_c;
        }
        app->have_sample = true;
        app->t_last_sample_us = now;
    }
}

/* One control period of the calibration (calib.h): its stair, or the controller holding its
 * set-point; at its end neutral for this period, then the normal depth hold at the depth it gives. */
static void calibrate(app_t *app, uint32_t now)
{
    calib_out_t o = calib_step(&app->cal, app->depth_um, now, APP_PERIOD_US);
    if (o.kind == CALIB_OUT_PWM) {
        app->ctl.started = 0;               /* the law is not in charge: its filters restart at the next hold */
        output(app, o.pwm_us);
    } else if (o.kind == CALIB_OUT_HOLD) {
        if (o.restart) {
            app->ctl.started = 0;
        }
        abc_step(&app->ctl, app->depth_um, o.setpoint_um);
        app->control_steps += 1u;
        output(app, (uint16_t)app->ctl.pwm);
    } else {
        app_set_setpoint(app, o.setpoint_um);
        app->ctl.started = 0;
        output(app, pwm_neutral());
        return;
    }
    calib_record(&app->cal, app->depth_um, app->pwm_us);
}

void app_step(app_t *app)
{
    uint32_t now = abc_hal_micros();
    app->t_pass_us = now;
    app->passes += 1u;
    app->fault_now = 0u;
    poll_sensor(app, now);

    if (app->mode == APP_MODE_ARMING) {
        if (!app->armed_time && elapsed(now, app->t_boot_us, APP_RT(arming_us))) {
            app->armed_time = true;
        }
        /* the loop starts only after the arming time and a PROM that passed its CRC (a sample) */
        if (app->armed_time && app->have_sample && app->sensor.healthy) {
            app->mode = APP_MODE_CONTROL;
            app->t_next_ctl_us = now;
            app->ctl.started = 0;
        }
    } else if (app->mode == APP_MODE_FAULT) {
        if (app->have_sample && app->sensor.healthy) {
            app->mode = APP_MODE_CONTROL;  /* resume: filters restart at the measurement */
            app->t_next_ctl_us = now;
        }
    }

    if (app->mode == APP_MODE_CONTROL && (int32_t)(now - app->t_next_ctl_us) >= 0) {
        bool bus_failed = false;
        if (!app->have_sample && app->bus_trouble) {      /* a period the bus kept from its sample */
            app->bus_failed_periods += 1u;
            if (app->bus_fail_run != UINT16_MAX) {
                app->bus_fail_run += 1u;
            }
            bus_failed = app->bus_fail_run >= (uint16_t)APP_BUS_FAIL_PERIODS;
        } else if (app->have_sample) {
            app->bus_fail_run = 0u;
        }
        app->bus_trouble = false;
        if (bus_failed) {
            fail(app, APP_FAULT_SENSOR_BUS);
        } else if ((uint32_t)(now - app->t_last_sample_us) > APP_SAMPLE_TIMEOUT_US) {
            fail(app, APP_FAULT_SAMPLE_TIMEOUT);
        } else {
            app->t_next_ctl_us += APP_PERIOD_US;
            if ((int32_t)(now - app->t_next_ctl_us) >= 0) {
                app->t_next_ctl_us = now + APP_PERIOD_US;  /* overrun: do not try to catch up */
            }
            app->have_sample = false;
            if (app->armed && calib_active(&app->cal)) {   /* a mode change away from ALT_HOLD aborts it (gcs.c) */
                calibrate(app, now);
            } else if (app->armed && app->depth_hold) {   /* MANUAL (gcs.c): neutral, as disarmed */
                abc_step(&app->ctl, app->depth_um, app->setpoint_um);
                app->control_steps += 1u;
                output(app, (uint16_t)app->ctl.pwm);
            } else {
                calib_stop(&app->cal, CALIB_END_DISARMED);
                app->ctl.started = 0;
                output(app, pwm_neutral());
            }
            if (app->hook != (app_hook_t)0) {
                app->hook(app, app->hook_ctx);
            }
        }
    }
    abc_hal_watchdog_refresh();
}
