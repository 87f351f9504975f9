/*
 * telem_link.h - what the telemetry modules share (telemetry.c, gcs.c, params.c); not for the rest
 * of the application. Needs the generated MAVLink C library (through abc_mavlink.h).
 */
#ifndef TELEM_LINK_H
#define TELEM_LINK_H

#include <stddef.h>
#include <stdint.h>

#include "abc_mavlink.h"
#include "telemetry.h"

#define TELEM_COMPID 1u

/* The channel status every frame is packed with (sequence number, signing). With the helpers defined
 * once (abc_mavlink.c) the library's own status is a single object too; the modules still pack with
 * the _pack_status functions and this one, so that nothing depends on how the library is linked. */
mavlink_status_t *telem_status(void);
/* The one buffer every frame is packed into, then sent with telem_send before the next is packed. */
mavlink_message_t *telem_tx(void);

/* Pack-and-send helpers: every frame goes through telem_send (counted; signed with a key). */
void telem_send(telem_t *t, const mavlink_message_t *msg);
/* COMMAND_ACK to (to_sys, to_comp); tag in result_param2 (docs/telemetry.md, "Reliability"). */
void telem_ack(telem_t *t, uint16_t command, uint8_t result, int32_t tag, uint8_t to_sys, uint8_t to_comp);
/* 1 when a frame addressed to (sys, comp) is for this vehicle (0 = broadcast). */
int telem_for_us(uint8_t sys, uint8_t comp);
/* Append a NUL-terminated string, or the decimal digits of v, to the NUL-terminated string s (size n), truncating. */
void telem_append_str(char *s, size_t n, const char *a);
void telem_append_u32(char *s, size_t n, uint32_t v);
/* Queue a STATUSTEXT for the next free slot of the STATUSTEXT budget (one at a time; a newer one
 * replaces an unsent one). */
void telem_note(telem_t *t, uint8_t severity, const char *text);

#endif /* TELEM_LINK_H */
