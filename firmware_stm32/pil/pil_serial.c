/*
 * pil_serial.c - PROCESSOR-IN-THE-LOOP IMAGE FOR THE BOARD (`make pil-image`). NOT THE APPLICATION:
 * no sensor loop, no arming; the ESC is held at neutral from board_init on, forever.
 *
 * The board layer (clock, time base, PWM at neutral, USART1, watchdog) and the generated controller
 * (the same abc_controller.c, compiled with the same flags as in the flight image) behind a small
 * request/reply protocol in MAVLink 2 TUNNEL frames (#385) on USART1. host/pil/serial_link.py is the
 * PC side (`abcdepth pil --port`); docs/pil.md "PIL over the serial port" has the protocol.
 *
 * A request is TUNNEL payload_type PIL_PAYLOAD_TYPE, payload = op (1 byte), seq (uint32 LE), body.
 * The reply has the same seq and op | 0x80. A request whose seq equals the last one's is answered
 * with the stored reply and not run again (the PC resends when a reply does not come: a lost request
 * and a lost reply look the same to it), so every request is run at most once.
 *
 *   INFO         -> magic "PIL2", state bytes (u16), steps per request (u8), CYCCNT on (u8),
 *                   HCLK (u32), generated-sources hash (16 chars), profile sha256 (16 chars)
 *   INIT         -> abc_init(&state); crc32(state)
 *   STATE_WRITE  off (u16), n (u8), n bytes -> copied into the state at off; crc32(state)
 *   STATE_READ   off (u16), n (u8) -> off, n, n bytes of the state
 *   STEPS        n (u8), n x (depth_um i32, setpoint_um i32) -> n, n x (pwm i32, cycles u32), crc32(state)
 *
 * cycles: DWT_CYCCNT read before and after abc_step, interrupts off between the two reads (a UART byte
 * at 115200 baud comes every 87 us, 15,600 cycles: it waits in the data register meanwhile).
 * C99, -Werror with the firmware's flags.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "abc_controller.h"
#include "abc_hal.h"
#include "board.h"

#define MAVLINK_COMM_NUM_BUFFERS 1
#include "common/mavlink.h"

#ifndef PIL_SOURCES_HASH
#error "PIL_SOURCES_HASH: the build (host/pil/serial_build.py) defines it"
#endif

#define PIL_PAYLOAD_TYPE 0xA7C1u  /* TUNNEL payload_type of this protocol (private range) */
#define PIL_SYSID        1u
#define PIL_COMPID       MAV_COMP_ID_USER1
#define PIL_STEPS_MAX    14u      /* 10 + 8 n bytes of reply <= TUNNEL's 128 */

enum { OP_INFO = 1, OP_INIT = 2, OP_STATE_WRITE = 3, OP_STATE_READ = 4, OP_STEPS = 5, OP_ERROR = 0x7F };

#define DEMCR      (*(volatile uint32_t *)0xE000EDFCu)
#define DWT_CTRL   (*(volatile uint32_t *)0xE0001000u)
#define DWT_CYCCNT (*(volatile uint32_t *)0xE0001004u)

abc_state_t pil_state;
static uint8_t s_reply[128];
static uint8_t s_reply_len;
static uint32_t s_last_seq;
static int s_have_last;
static uint8_t s_frame[MAVLINK_MAX_PACKET_LEN];

/* CRC-32 (IEEE 802.3, reflected, zlib's crc32), bit by bit: a few thousand cycles, outside the step */
static uint32_t crc32(const uint8_t *p, size_t n)
{
    uint32_t c = 0xFFFFFFFFu;
    size_t i;
    int k;

    for (i = 0u; i < n; i++) {
        c ^= p[i];
        for (k = 0; k < 8; k++) {
            c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
        }
    }
    return ~c;
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* Every byte queued (the TX ring drains by interrupt); the watchdog fed meanwhile. */
static void send_all(const uint8_t *p, size_t n)
{
    while (n > 0u) {
        size_t k = board_uart_write(p, n);

        p += k;
        n -= k;
        board_watchdog_refresh();
        if (n > 0u) {
            abc_hal_idle();
        }
    }
}

static void send_reply(void)
{
    mavlink_message_t msg;
    uint16_t len;

    mavlink_msg_tunnel_pack_chan((uint8_t)PIL_SYSID, (uint8_t)PIL_COMPID, MAVLINK_COMM_0, &msg, 0u, 0u,
                                 (uint16_t)PIL_PAYLOAD_TYPE, s_reply_len, s_reply);
    len = mavlink_msg_to_send_buffer(s_frame, &msg);
    send_all(s_frame, len);
}

static void copy_hash(uint8_t *dst, const char *src)
{
    size_t i;

    for (i = 0u; i < 16u; i++) {
        dst[i] = (uint8_t)src[i];
    }
}

/* Run request (op, body of n bytes) into s_reply (after its op and seq). */
static void run(uint8_t op, const uint8_t *b, uint8_t n)
{
    uint8_t *r = &s_reply[5];
    uint8_t len = 0u;
    uint32_t off, cnt, i;

    switch (op) {
    case OP_INFO:
        r[0] = 'P'; r[1] = 'I'; r[2] = 'L'; r[3] = '2';
        r[4] = (uint8_t)sizeof pil_state;
        r[5] = (uint8_t)(sizeof pil_state >> 8);
        r[6] = (uint8_t)PIL_STEPS_MAX;
        r[7] = (uint8_t)((DWT_CTRL & 1u) != 0u);
        put_u32(&r[8], board_clocks()->hclk_hz);
        copy_hash(&r[12], PIL_SOURCES_HASH);
        copy_hash(&r[28], ABC_PROFILE_SHA256);
        len = 44u;
        break;
    case OP_INIT:
        abc_init(&pil_state);
        put_u32(r, crc32((const uint8_t *)&pil_state, sizeof pil_state));
        len = 4u;
        break;
    case OP_STATE_WRITE:
    case OP_STATE_READ:
        if (n < 3u) {
            op = OP_ERROR;
            break;
        }
        off = (uint32_t)b[0] | ((uint32_t)b[1] << 8);
        cnt = b[2];
        if (off + cnt > sizeof pil_state || cnt > 112u || (op == OP_STATE_WRITE && n != 3u + cnt)) {
            op = OP_ERROR;
            break;
        }
        if (op == OP_STATE_WRITE) {
            memcpy((uint8_t *)&pil_state + off, &b[3], cnt);
            put_u32(r, crc32((const uint8_t *)&pil_state, sizeof pil_state));
            len = 4u;
        } else {
            r[0] = b[0];
            r[1] = b[1];
            r[2] = (uint8_t)cnt;
            memcpy(&r[3], (const uint8_t *)&pil_state + off, cnt);
            len = (uint8_t)(3u + cnt);
        }
        break;
    case OP_STEPS:
        if (n < 1u || b[0] > PIL_STEPS_MAX || n != 1u + 8u * b[0]) {
            op = OP_ERROR;
            break;
        }
        cnt = b[0];
        r[0] = (uint8_t)cnt;
        for (i = 0u; i < cnt; i++) {
            int32_t z = (int32_t)get_u32(&b[1u + 8u * i]);
            int32_t zd = (int32_t)get_u32(&b[5u + 8u * i]);
            uint32_t c0, c1;

            __asm volatile ("cpsid i" ::: "memory");
            c0 = DWT_CYCCNT;
            abc_step(&pil_state, z, zd);
            c1 = DWT_CYCCNT;
            __asm volatile ("cpsie i" ::: "memory");
            put_u32(&r[1u + 8u * i], (uint32_t)pil_state.pwm);
            put_u32(&r[5u + 8u * i], c1 - c0);
        }
        put_u32(&r[1u + 8u * cnt], crc32((const uint8_t *)&pil_state, sizeof pil_state));
        len = (uint8_t)(5u + 8u * cnt);
        break;
    default:
        op = OP_ERROR;
        break;
    }
    if (op == OP_ERROR) {
        len = 0u;
    }
    s_reply[0] = (uint8_t)(op | 0x80u);
    s_reply_len = (uint8_t)(5u + len);
}

static void on_frame(const mavlink_message_t *msg)
{
    mavlink_tunnel_t t;
    uint32_t seq;

    if (msg->msgid != MAVLINK_MSG_ID_TUNNEL) {
        return;
    }
    mavlink_msg_tunnel_decode(msg, &t);
    if (t.payload_type != PIL_PAYLOAD_TYPE || t.payload_length < 5u || t.payload_length > sizeof t.payload) {
        return;
    }
    seq = get_u32(&t.payload[1]);
    if (!(s_have_last && seq == s_last_seq)) {   /* a resend of the last request: its stored reply */
        s_reply[0] = 0u;
        run(t.payload[0], &t.payload[5], (uint8_t)(t.payload_length - 5u));
        put_u32(&s_reply[1], seq);
        s_last_seq = seq;
        s_have_last = 1;
    }
    send_reply();
}

int main(void)
{
    mavlink_message_t msg;
    mavlink_status_t status;
    uint8_t rx[64];

    (void)board_init();                        /* ESC at neutral, watchdog running */
    DEMCR |= (1u << 24);                       /* TRCENA: the DWT on */
    DWT_CYCCNT = 0u;
    DWT_CTRL |= 1u;                            /* CYCCNTENA */
    abc_init(&pil_state);
    memset(&status, 0, sizeof status);
    for (;;) {
        size_t n = board_uart_read(rx, sizeof rx);
        size_t i;

        board_watchdog_refresh();
        (void)board_pwm_write_us((uint16_t)BOARD_PWM_NEUTRAL_US);
        for (i = 0u; i < n; i++) {
            if (mavlink_parse_char(MAVLINK_COMM_0, rx[i], &msg, &status) != 0u) {
                on_frame(&msg);
            }
        }
        if (n == 0u) {
            abc_hal_idle();
        }
    }
}
