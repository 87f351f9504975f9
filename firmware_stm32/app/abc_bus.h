/*
 * abc_bus.h - the narrow I2C bus interface the portable drivers use.
 *
 * A board port (STM32 I2C peripheral, a host fake, a bit-banged bus) fills in
 * an abc_bus_t; drivers only ever call through it. Time is not part of the
 * interface: drivers take the current time as an argument from their caller.
 *
 * C99, no register headers, no dynamic memory.
 */
#ifndef ABC_BUS_H
#define ABC_BUS_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Return codes of the bus functions: 0 on success, one of these otherwise. */
#define ABC_BUS_OK        0    /* transfer completed, every byte acknowledged */
#define ABC_BUS_ENACK    (-1)  /* address or data byte not acknowledged       */
#define ABC_BUS_ETIMEOUT (-2)  /* transfer did not finish within the port's bound */
#define ABC_BUS_EBUS     (-3)  /* bus error: arbitration lost, misplaced START/STOP, stuck line */

typedef struct abc_bus {
    /* Send n bytes from buf to 7-bit address addr7 as one transfer (START, addr+W, bytes, STOP);
     * returns 0 or ABC_BUS_E*; returns within a bounded time; n >= 1. */
    int (*write)(void *ctx, uint8_t addr7, const uint8_t *buf, size_t n);

    /* Receive n bytes into buf from 7-bit address addr7 as one transfer (START, addr+R, bytes
     * ACKed except the last, STOP); returns 0 or ABC_BUS_E*; buf content is unspecified on error. */
    int (*read)(void *ctx, uint8_t addr7, uint8_t *buf, size_t n);

    /* Port state handed back unchanged as the first argument of write and read. */
    void *ctx;
} abc_bus_t;

#ifdef __cplusplus
}
#endif

#endif /* ABC_BUS_H */
