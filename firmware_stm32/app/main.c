/*
 * main.c - the firmware's entry: bring the port up, then the superloop forever.
 * Portable: the board (or the host port) behind abc_hal.h does the rest.
 */
#include "abc_hal.h"
#include "app.h"
#include "params.h"
#include "telemetry.h"

static app_t g_app;
static telem_t g_telem;

int main(void)
{
    (void)abc_hal_init();
    (void)params_boot();   /* the stored parameters (flash), or the profile's */
    app_init(&g_app);
    telem_init(&g_telem);
    for (;;) {
        app_step(&g_app);
        telem_poll(&g_telem, &g_app);
        abc_hal_idle();   /* sleep until the next interrupt (SysTick: at most 1 ms) */
    }
}
