/*
 * param_store.c - the parameter log in two flash sectors (param_store.h). abc_hal.h only.
 */
#include "param_store.h"

#include "abc_hal.h"

#define HDR_WORDS 3u   /* magic | layout, seq, n */

uint32_t pstore_crc32(uint32_t crc, const uint8_t *p, uint32_t n)
{
    uint32_t i, k;
    crc = ~crc;
    for (i = 0u; i < n; ++i) {
        crc ^= p[i];
        for (k = 0u; k < 8u; ++k) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

static uint32_t rd32(uint32_t sector, uint32_t off)
{
    uint8_t b[4];
    if (abc_hal_param_read(sector, off, b, 4u) != 0) {
        return PSTORE_NONE;
    }
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}

static void put32(uint8_t *b, uint32_t w)
{
    b[0] = (uint8_t)w; b[1] = (uint8_t)(w >> 8); b[2] = (uint8_t)(w >> 16); b[3] = (uint8_t)(w >> 24);
}

/* CRC of the n words at off of sector */
static uint32_t crc_words(uint32_t sector, uint32_t off, uint32_t n)
{
    uint32_t crc = 0u, i;
    uint8_t b[4];
    for (i = 0u; i < n; ++i) {
        put32(b, rd32(sector, off + 4u * i));
        crc = pstore_crc32(crc, b, 4u);
    }
    return crc;
}

pstore_status_t pstore_load(pstore_t *s, uint32_t layout, uint32_t *out, uint32_t n)
{
    const uint32_t size = abc_hal_param_sector_size();
    uint32_t sec, best_off = 0u, best_sec = 0u, i;
    int seen_records = 0, seen_other = 0;
    s->seq = 0u;
    s->active = 0u;
    s->skipped_bad = 0u;
    for (sec = 0u; sec < ABC_HAL_PARAM_SECTORS; ++sec) {
        uint32_t off = 0u;
        s->free_off[sec] = PSTORE_NONE;
        while (off + 4u * (HDR_WORDS + 1u) <= size) {
            uint32_t w0 = rd32(sec, off), seq, cnt, len;
            if (w0 == 0xFFFFFFFFu) {
                s->free_off[sec] = off;          /* programmed in order: erased from here on */
                break;
            }
            seen_records = 1;
            seq = rd32(sec, off + 4u);
            cnt = rd32(sec, off + 8u);
            if ((w0 & 0xFFFF0000u) != PSTORE_MAGIC || cnt > PSTORE_MAX_VALUES) {
                s->skipped_bad = 1u;             /* not a record start: nothing after it can be trusted */
                break;
            }
            len = HDR_WORDS + cnt + 1u;
            if (off + 4u * len > size) {
                s->skipped_bad = 1u;
                break;
            }
            if (crc_words(sec, off, HDR_WORDS + cnt) != rd32(sec, off + 4u * (HDR_WORDS + cnt))) {
                s->skipped_bad = 1u;             /* cut short or damaged: skip it */
            } else if ((w0 & 0xFFFFu) != (layout & 0xFFFFu) || cnt != n) {
                seen_other = 1;
            } else if (seq >= s->seq && seq != 0xFFFFFFFFu) {
                s->seq = seq;
                best_sec = sec;
                best_off = off;
            }
            off += 4u * len;
            if (off + 4u * (HDR_WORDS + 1u) > size) {
                s->free_off[sec] = PSTORE_NONE;  /* full */
            }
        }
    }
    if (s->seq == 0u) {
        return !seen_records ? PSTORE_EMPTY : (seen_other && !s->skipped_bad ? PSTORE_OTHER_LAYOUT : PSTORE_BAD);
    }
    s->active = (uint8_t)best_sec;
    for (i = 0u; i < n; ++i) {
        out[i] = rd32(best_sec, best_off + 4u * (HDR_WORDS + i));
    }
    return PSTORE_LOADED;
}

/* program one word at off of sector; 0, or -1 when the flash refused it or does not read it back */
static int put_word(uint32_t sec, uint32_t off, uint32_t w)
{
    return (abc_hal_param_program(sec, off, &w, 1u) == 0 && rd32(sec, off) == w) ? 0 : -1;
}

/* program the record at off of sector, word by word in order (CRC computed on the way: no copy of the
 * record on the stack), each read back */
static int write_record(pstore_t *s, uint32_t sec, uint32_t off, uint32_t layout, const uint32_t *vals, uint32_t n)
{
    uint32_t crc = 0u, i, w;
    uint8_t b[4];
    int r = 0;
    s->writes += 1u;
    for (i = 0u; i < HDR_WORDS + n && r == 0; ++i) {
        w = i == 0u ? (PSTORE_MAGIC | (layout & 0xFFFFu)) : i == 1u ? s->seq + 1u : i == 2u ? n : vals[i - HDR_WORDS];
        put32(b, w);
        crc = pstore_crc32(crc, b, 4u);
        r = put_word(sec, off + 4u * i, w);
    }
    if (r == 0) {
        r = put_word(sec, off + 4u * (HDR_WORDS + n), crc);
    }
    if (r != 0) {
        s->errors += 1u;
        s->free_off[sec] = PSTORE_NONE;          /* do not append after a failed write */
        return -1;
    }
    s->seq += 1u;
    s->active = (uint8_t)sec;
    s->free_off[sec] = off + 4u * (HDR_WORDS + n + 1u);
    if (s->free_off[sec] + 4u * (HDR_WORDS + 1u) > abc_hal_param_sector_size()) {
        s->free_off[sec] = PSTORE_NONE;
    }
    return 0;
}

/* every byte of the sector erased (0xFF) */
static int blank(uint32_t sec)
{
    const uint32_t size = abc_hal_param_sector_size();
    uint32_t off;
    for (off = 0u; off < size; off += 4u) {
        if (rd32(sec, off) != 0xFFFFFFFFu) {
            return 0;
        }
    }
    return 1;
}

int pstore_save(pstore_t *s, uint32_t layout, const uint32_t *vals, uint32_t n, int may_erase)
{
    const uint32_t size = abc_hal_param_sector_size();
    const uint32_t bytes = 4u * (HDR_WORDS + n + 1u);
    uint32_t sec = s->active, other;
    if (n > PSTORE_MAX_VALUES) {
        return -1;
    }
    if (s->free_off[sec] != PSTORE_NONE && s->free_off[sec] + bytes <= size) {
        return write_record(s, sec, s->free_off[sec], layout, vals, n);
    }
    other = sec ^ 1u;
    if (s->free_off[other] != 0u || !blank(other)) {  /* not blank (or an erase was cut short): erase first */
        if (!may_erase) {
            return 1;
        }
        s->erases += 1u;
        if (abc_hal_param_erase(other) != 0) {
            s->errors += 1u;
            return -1;
        }
        s->free_off[other] = 0u;
    }
    return write_record(s, other, 0u, layout, vals, n);
}
