/*
 * abc_mavlink.h - the application's one include of the MAVLink C library (pymavlink's mavgen output).
 *
 * One channel, MAVLINK_COMM_0 (the UART): one parse buffer and one status (the library's default is
 * 4 on a bare-metal target and 16 on the host, 291 + 24 bytes of RAM each).
 * The checksum table of only the messages the vehicle parses: abc_mavlink_rx.h, written next to the
 * library by codegen/telemetry.py (RECEIVED); the whole table of common.xml is 2.5 KB of flash.
 * A frame of another id fails its checksum in the parser and is dropped, as it would be ignored.
 * MAVLINK_SEPARATE_HELPERS: the library's helpers (framing, checksums, signing's SHA-256, the parser)
 * are declared here and defined once, in abc_mavlink.c, instead of a static inline copy in every
 * module that packs or parses a frame (2-3 copies, about 1.5 KB each); their state (the channel's
 * parse buffer and status) is then one object for the whole application.
 */
#ifndef ABC_MAVLINK_H
#define ABC_MAVLINK_H

#define MAVLINK_COMM_NUM_BUFFERS 1
#define MAVLINK_SEPARATE_HELPERS
#include "abc_mavlink_rx.h"
#include "common/mavlink.h"

#endif /* ABC_MAVLINK_H */
