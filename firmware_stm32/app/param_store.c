/*
 * param_store.c - the parameter log in two flash sectors (param_store.h). abc_hal.h only.
 */
#include "param_store.h"

#include "abc_hal.h"

#define HDR_WORDS 3u   /* magic | layout, seq, n */
#define REC_MAX_WORDS (HDR_WORDS + PSTORE_MAX_VALUES + 1u)

/* CRC-32 by a 256-entry table (one lookup per byte, Sarwate), built in RAM at the first use: the boot
 * scan of a full log costs about 25 instructions a word instead of the bitwise CRC's 150 or so, and the
 * table costs no flash (issue 24: the scan runs under the watchdog). */
static uint32_t s_crc_table[256];

static void crc_table_init(void)
{
    uint32_t i, k, c;
    if (s_crc_table[128] != 0u) {                /* entry 128 is 0xEDB88320: never 0 once built */
        return;
    }
    for (i = 0u; i < 256u; ++i) {
        c = i;
        for (k = 0u; k < 8u; ++k) {
            c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
        }
        s_crc_table[i] = c;
    }
}

/* one little-endian word into a running (inverted) CRC */
static uint32_t crc_step_word(uint32_t c, uint32_t w)
{
    c ^= w;
    c = (c >> 8) ^ s_crc_table[c & 0xFFu];
    c = (c >> 8) ^ s_crc_table[c & 0xFFu];
    c = (c >> 8) ^ s_crc_table[c & 0xFFu];
    c = (c >> 8) ^ s_crc_table[c & 0xFFu];
    return c;
}

uint32_t pstore_crc32(uint32_t crc, const uint8_t *p, uint32_t n)
{
    uint32_t i;
    crc_table_init();
    crc = ~crc;
    for (i = 0u; i < n; ++i) {
        crc = (crc >> 8) ^ s_crc_table[(crc ^ p[i]) & 0xFFu];
    }
    return ~crc;
}

static uint32_t rd32(uint32_t sector, uint32_t off)
{
    uint32_t w;
    if (abc_hal_param_read(sector, off, &w, 4u) != 0) {   /* little endian, as the record is */
        return PSTORE_NONE;
    }
    return w;
}

/* the CRC of the n words of w (the bytes of the words, little endian: as zlib.crc32 of the record) */
static uint32_t crc_words(const uint32_t *w, uint32_t n)
{
    uint32_t c = 0xFFFFFFFFu, i;
    crc_table_init();
    for (i = 0u; i < n; ++i) {
        c = crc_step_word(c, w[i]);
    }
    return ~c;
}

/* the record at off of sec read whole into rec (one read); its length in words, 0 when there is none
 * (erased: *erased = 1), or it is not a record start, or it does not fit */
static uint32_t read_record(uint32_t sec, uint32_t off, uint32_t size, uint32_t *rec, int *erased)
{
    uint32_t len;
    *erased = 0;
    if (abc_hal_param_read(sec, off, rec, 4u * HDR_WORDS) != 0) {
        return 0u;
    }
    if (rec[0] == 0xFFFFFFFFu) {
        *erased = 1;                             /* programmed in order: erased from here on */
        return 0u;
    }
    if ((rec[0] & 0xFFFF0000u) != PSTORE_MAGIC || rec[2] > PSTORE_MAX_VALUES) {
        return 0u;                               /* not a record start: nothing after it can be trusted */
    }
    len = HDR_WORDS + rec[2] + 1u;
    if (off + 4u * len > size ||
        abc_hal_param_read(sec, off + 4u * HDR_WORDS, &rec[HDR_WORDS], 4u * (len - HDR_WORDS)) != 0) {
        return 0u;
    }
    return len;
}

static int record_good(const uint32_t *rec, uint32_t len)
{
    return crc_words(rec, len - 1u) == rec[len - 1u];
}

/* the sequence number of the first record of sec when it is complete and good, else 0 */
static uint32_t first_seq(uint32_t sec, uint32_t size, uint32_t *rec)
{
    int erased;
    uint32_t len = read_record(sec, 0u, size, rec, &erased);
    return (len != 0u && record_good(rec, len) && rec[1] != 0xFFFFFFFFu) ? rec[1] : 0u;
}

#define SEEN_RECORDS 1u
#define SEEN_OTHER 2u

/* walk sec from its start to its first erased word: free_off, the newest good record of (layout, n)
 * (*best_seq, *best_off; *best_seq stays when there is none newer), what else was there (*seen) */
static void scan_sector(pstore_t *s, uint32_t sec, uint32_t size, uint32_t layout, uint32_t n,
                        uint32_t *rec, uint32_t *best_seq, uint32_t *best_off, uint32_t *seen)
{
    uint32_t off = 0u, len;
    int erased;
    s->free_off[sec] = PSTORE_NONE;
    while (off + 4u * (HDR_WORDS + 1u) <= size) {
        len = read_record(sec, off, size, rec, &erased);
        if (erased) {
            s->free_off[sec] = off;
            return;
        }
        *seen |= SEEN_RECORDS;
        if (len == 0u) {
            s->skipped_bad = 1u;
            return;
        }
        if (!record_good(rec, len)) {
            s->skipped_bad = 1u;                 /* cut short or damaged: skip it */
        } else if ((rec[0] & 0xFFFFu) != (layout & 0xFFFFu) || rec[2] != n) {
            *seen |= SEEN_OTHER;
        } else if (rec[1] >= *best_seq && rec[1] != 0xFFFFFFFFu) {
            *best_seq = rec[1];
            *best_off = off;
        }
        off += 4u * len;
    }
}

/* The sector whose first record is the newer is scanned first: every record of the newer sector was
 * written after every record of the older one (a sector is erased before its first record), so the older
 * sector is read only when the newer has no good record of this layout. A sector whose first record is
 * damaged counts as the older: the log never appends after a damaged record (pstore_save erases first). */
pstore_status_t pstore_load(pstore_t *s, uint32_t layout, uint32_t *out, uint32_t n)
{
    const uint32_t size = abc_hal_param_sector_size();
    uint32_t rec[REC_MAX_WORDS];
    uint32_t order[ABC_HAL_PARAM_SECTORS], k, best_seq = 0u, best_off = 0u, best_sec = 0u, seen = 0u;
    s->seq = 0u;
    s->active = 0u;
    s->skipped_bad = 0u;
    s->erasing = 0u;
    order[0] = first_seq(1u, size, rec) > first_seq(0u, size, rec) ? 1u : 0u;
    order[1] = order[0] ^ 1u;
    for (k = 0u; k < ABC_HAL_PARAM_SECTORS; ++k) {
        uint32_t sec = order[k];
        if (best_seq != 0u) {                    /* found in the newer sector: the older only for its free offset */
            s->free_off[sec] = rd32(sec, 0u) == 0xFFFFFFFFu ? 0u : PSTORE_NONE;
            continue;
        }
        scan_sector(s, sec, size, layout, n, rec, &best_seq, &best_off, &seen);
        if (best_seq != 0u) {
            best_sec = sec;
        }
    }
    if (best_seq == 0u) {
        return (seen & SEEN_RECORDS) == 0u ? PSTORE_EMPTY :
               ((seen & SEEN_OTHER) != 0u && !s->skipped_bad ? PSTORE_OTHER_LAYOUT : PSTORE_BAD);
    }
    s->seq = best_seq;
    s->active = (uint8_t)best_sec;
    if (abc_hal_param_read(best_sec, best_off + 4u * HDR_WORDS, out, 4u * n) != 0) {
        return PSTORE_BAD;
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
    uint32_t crc = 0xFFFFFFFFu, i, w;
    int r = 0;
    s->writes += 1u;
    crc_table_init();
    for (i = 0u; i < HDR_WORDS + n && r == 0; ++i) {
        w = i == 0u ? (PSTORE_MAGIC | (layout & 0xFFFFu)) : i == 1u ? s->seq + 1u : i == 2u ? n : vals[i - HDR_WORDS];
        crc = crc_step_word(crc, w);
        r = put_word(sec, off + 4u * i, w);
    }
    if (r == 0) {
        r = put_word(sec, off + 4u * (HDR_WORDS + n), ~crc);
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

/* the erase of sector `sec` started (or running): 1 while it runs, 0 when it ended well (the sector is
 * free from its start), < 0 when it failed */
static int erase_done(pstore_t *s, uint32_t sec)
{
    int b = abc_hal_param_busy();
    if (b > 0) {
        s->erasing = (uint8_t)(sec + 1u);
        return 1;
    }
    s->erasing = 0u;
    if (b < 0) {
        s->errors += 1u;
        return -1;
    }
    s->free_off[sec] = 0u;
    return 0;
}

int pstore_erasing(const pstore_t *s)
{
    return s->erasing != 0u;
}

int pstore_save(pstore_t *s, uint32_t layout, const uint32_t *vals, uint32_t n, int may_erase)
{
    const uint32_t size = abc_hal_param_sector_size();
    const uint32_t bytes = 4u * (HDR_WORDS + n + 1u);
    uint32_t sec = s->active, other;
    int r;
    if (n > PSTORE_MAX_VALUES || size == 0u) {
        return -1;                               /* size 0: no parameter flash on this part (said at boot) */
    }
    other = sec ^ 1u;
    if (s->erasing != 0u) {                      /* an erase started by an earlier call */
        r = erase_done(s, (uint32_t)s->erasing - 1u);
        if (r != 0) {
            return r;
        }
    } else if (s->free_off[sec] != PSTORE_NONE && s->free_off[sec] + bytes <= size) {
        return write_record(s, sec, s->free_off[sec], layout, vals, n);
    } else if (s->free_off[other] != 0u || !blank(other)) {  /* not blank (or an erase was cut short) */
        if (!may_erase) {
            return 1;
        }
        s->erases += 1u;
        if (abc_hal_param_erase(other) != 0) {
            s->errors += 1u;
            return -1;
        }
        r = erase_done(s, other);                /* a port that erases at once, or a stalled core: done */
        if (r != 0) {
            return r;
        }
    }
    return write_record(s, other, 0u, layout, vals, n);
}
