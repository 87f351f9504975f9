/*
 * gcs_link.h - the MAVLink side of gcs.c and param_proto.c, for telemetry.c (needs the MAVLink library: abc_mavlink.h).
 */
#ifndef GCS_LINK_H
#define GCS_LINK_H

#include "gcs.h"
#include "telem_link.h"

void gcs_init(void);
/* Act on a ground-station message that passed the uplink policy; 1 when it was one of gcs.c's. */
int gcs_handle(telem_t *t, app_t *app, const mavlink_message_t *msg);
void gcs_send_heartbeat(telem_t *t, const app_t *app);
void gcs_send_sys_status(telem_t *t, const app_t *app, uint32_t now);
void gcs_send_vfr_hud(telem_t *t, const app_t *app);

/* The parameter protocol (param_proto.c) */
void param_proto_init(void);
/* PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET; 1 when it was one of these. */
int param_proto_handle(telem_t *t, app_t *app, const mavlink_message_t *msg);
/* The paced PARAM_VALUE stream and a deferred flash write; call every pass. */
void param_proto_poll(telem_t *t, app_t *app, uint32_t now);
/* A new SYSID_MYGCS waits for a frame from its system id at most this long, then the old value stays. */
#define PARAM_GCS_CONFIRM_S 30u
/* The system id a new SYSID_MYGCS waits to hear (taken as a ground station meanwhile), or 0. */
uint8_t param_proto_gcs_pending(void);
/* A frame from sysid passed the uplink policy: a pending SYSID_MYGCS of that id takes effect. */
void param_proto_heard(app_t *app, uint8_t sysid);

#endif /* GCS_LINK_H */
