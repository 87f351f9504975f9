/*
 * param_store.h - the parameter values in flash: a log of records over two erasable sectors
 * (abc_hal_param_*), each record with a sequence number and a CRC-32, so that a power cut at any
 * moment leaves the newest complete record readable (docs/telemetry.md, "Parameter storage").
 *
 * Record (32-bit words, little endian): magic PSTORE_MAGIC | layout (16 bits), sequence number,
 * n (values), n values, CRC-32 (IEEE 802.3, as zlib.crc32) of the bytes of the words before it.
 * Records are appended to the sector of the newest one; when it is full, the other sector is
 * erased and the record written at its start (the old sector keeps the previous records until
 * the new one is complete). Portable: no registers.
 */
#ifndef PARAM_STORE_H
#define PARAM_STORE_H

#include <stdint.h>

#define PSTORE_MAGIC 0xA5C00000u   /* high half of word 0; the low half is the parameter layout */
#define PSTORE_MAX_VALUES 64u
#define PSTORE_NONE 0xFFFFFFFFu    /* free offset of a sector that takes no more appends */

typedef enum {
    PSTORE_EMPTY = 0,    /* nothing stored: the profile's values */
    PSTORE_LOADED,       /* the newest complete record of this layout */
    PSTORE_BAD,          /* records there, none complete with a good CRC: the profile's values */
    PSTORE_OTHER_LAYOUT  /* only records of another parameter layout: the profile's values */
} pstore_status_t;

typedef struct {
    uint32_t seq;             /* of the newest good record (0: none) */
    uint32_t free_off[2];     /* next free byte offset per sector, or PSTORE_NONE */
    uint32_t writes, erases, errors;
    uint8_t active;           /* the sector of the newest good record (appends go there) */
    uint8_t skipped_bad;      /* a damaged record was skipped while loading */
    uint8_t erasing;          /* 1 + the sector being erased (abc_hal_param_busy), or 0 */
} pstore_t;

/* Find the newest good record of `layout` with n values; copy them to out (left untouched otherwise). */
pstore_status_t pstore_load(pstore_t *s, uint32_t layout, uint32_t *out, uint32_t n);

/* Append a record of n values. Returns 0 when written and read back; 1 when nothing was written yet:
 * it needs a sector erase and may_erase is 0, or the erase it started (or one still running) has not
 * ended (call again later, with the newest values: the record goes in once the erase is over); < 0 on a
 * flash error or when there is no parameter flash (abc_hal_param_sector_size() 0: nothing tried,
 * nothing counted). */
int pstore_save(pstore_t *s, uint32_t layout, const uint32_t *vals, uint32_t n, int may_erase);

/* 1 while an erase pstore_save started has not been seen to end (pstore_save must be called again). */
int pstore_erasing(const pstore_t *s);

/* CRC-32 (reflected, polynomial 0xEDB88320, initial and final 0xFFFFFFFF) of n bytes, continuing crc. */
uint32_t pstore_crc32(uint32_t crc, const uint8_t *p, uint32_t n);

#endif /* PARAM_STORE_H */
