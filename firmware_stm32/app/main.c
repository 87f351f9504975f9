/*
 * main.c - the firmware's entry: bring the port up, then the superloop forever.
 * Portable: the board (or the host port) behind abc_hal.h does the rest.
 */
#include "abc_hal.h"
#include "app.h"

static app_t g_app;

int main(void)
{
    (void)abc_hal_init();
    app_init(&g_app);
    for (;;) {
        app_step(&g_app);
    }
}
