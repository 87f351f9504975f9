/*
 * params.c - the parameter table: the profile's values, the stored ones, range checks, the runtime
 * fields the application reads (APP_RT), the tunable gains through the controller's API. No MAVLink
 * here (param_proto.c speaks the protocol), no registers (abc_hal.h through param_store.c).
 */
#include "params.h"

#include <string.h>

#include "abc_hal.h"
#include "param_store.h"

typedef struct {
    char name[17];
    float lo, hi, dflt;
    uint32_t flags;
} param_def_t;

static const param_def_t k_params[APP_PARAM_N] = APP_PARAM_TABLE;
static const uint8_t k_order[APP_PARAM_ORDER_N > 0 ? APP_PARAM_ORDER_N : 1][2] = APP_PARAM_ORDER;

/* signed builds: each record also holds the signing-timestamp floor (two words after the values) */
#ifdef ABC_SIGNING
#define PARAMS_EXTRA 2u
#else
#define PARAMS_EXTRA 0u
#endif
#define PARAMS_WORDS (PARAMS_COUNT + PARAMS_EXTRA)

typedef char params_fit_store[(PARAMS_WORDS <= PSTORE_MAX_VALUES) ? 1 : -1];

app_rt_t g_app_rt;
static float g_values[PARAMS_COUNT];   /* the values in force (a gain: the one stored or accepted) */
static pstore_t g_store;
static uint8_t g_pending;              /* a record waits for an erase */
static params_origin_t g_origin;
/* write coalescing (params.h, PARAMS_WRITE_MIN_S): changed values wait in RAM for their record */
static uint8_t g_dirty;                /* values in force that no record holds yet */
static uint8_t g_recent;               /* a record was written less than PARAMS_WRITE_MIN_S ago (at g_t_write) */
static uint8_t g_idle_flush;           /* the thruster went idle with values waiting: write them soon */
static uint8_t g_was_idle;             /* the thruster was idle at the last params_flush */
static uint32_t g_t_write;             /* abc_hal_micros() of the last record written (or tried) */
static uint32_t g_coalesced;           /* accepted changes the rate limit held for a later record */
#ifdef ABC_SIGNING
static uint64_t g_sign_ts;             /* the signing-timestamp floor stored with the values */
#endif

/* the layout id: the application's set (from the contract) and the number of gains; a signed build's records
 * (with the timestamp floor) have their own, so that neither build reads the other's */
#ifdef ABC_SIGNING
#define PARAMS_LAYOUT_SIGNED 0x8000u
#else
#define PARAMS_LAYOUT_SIGNED 0u
#endif
#define PARAMS_LAYOUT (((uint32_t)(APP_PARAM_LAYOUT ^ ((uint32_t)PARAMS_N_TUNABLE << 8)) & 0xFFFFu) ^ PARAMS_LAYOUT_SIGNED)

static int32_t round_i(float x)
{
    return (int32_t)(x >= 0.0f ? x + 0.5f : x - 0.5f);
}

#define CONV_SCALE(v, k) round_i((v) * (k))
#define CONV_PERIOD_US(v, k) round_i(1000000.0f / (v))
#define PARAMS_APPLY_FIELD(ix, field, ctype, scale, conv) \
    if (idx == (uint32_t)(ix)) { g_app_rt.field = (ctype)CONV_##conv(v, scale); }

static void apply(uint32_t idx, float v)
{
    APP_PARAM_FIELDS(PARAMS_APPLY_FIELD)
}

/* signed, every frame is 13 bytes longer: the telemetry rate's bound is the signed budget's */
static float rate_cap(uint32_t idx, float v)
{
#ifdef ABC_SIGNING
    if (idx == (uint32_t)APP_PARAM_TELEM_RATE_HZ && v > APP_TELEM_RATE_MAX_SIGNED) {
        return APP_TELEM_RATE_MAX_SIGNED;
    }
#else
    (void)idx;
#endif
    return v;
}

static float dflt(uint32_t idx)
{
#if PARAMS_N_TUNABLE > 0
    if (idx >= APP_PARAM_N) {
        return abc_tunables[idx - APP_PARAM_N].dflt;
    }
#endif
    return rate_cap(idx, k_params[idx].dflt);
}

static int in_range(uint32_t idx, float v)
{
    float lo, hi;
    uint32_t bits;
    memcpy(&bits, &v, sizeof(bits));
    if (bits == 0x80000000u || ((bits & 0x7F800000u) == 0u && bits != 0u)) {
        return 0;   /* -0.0 and subnormals (what an integer's bits read as a float look like) */
    }
#if PARAMS_N_TUNABLE > 0
    if (idx >= APP_PARAM_N) {
        lo = abc_tunables[idx - APP_PARAM_N].lo;
        hi = abc_tunables[idx - APP_PARAM_N].hi;
    } else
#endif
    {
        lo = k_params[idx].lo;
        hi = rate_cap(idx, k_params[idx].hi);
        if ((k_params[idx].flags & APP_PARAM_F_WHOLE) != 0u && (float)round_i(v) != v) {
            return 0;
        }
    }
    return v >= lo && v <= hi;   /* false for NaN */
}

/* every order pair holds with value v at idx */
static int order_ok(uint32_t idx, float v)
{
    uint32_t k;
    for (k = 0u; k < (uint32_t)APP_PARAM_ORDER_N; ++k) {
        float a = k_order[k][0] == idx ? v : g_values[k_order[k][0]];
        float b = k_order[k][1] == idx ? v : g_values[k_order[k][1]];
        if (!(a <= b)) {
            return 0;
        }
    }
    return 1;
}

/* rules that are not ranges: the ground station's id is not the vehicle's own */
static int rules_ok(uint32_t idx, float v)
{
    if (idx == (uint32_t)APP_PARAM_SYSID_MYGCS && round_i(v) == (int32_t)APP_MAV_SYSID) {
        return 0;
    }
    return order_ok(idx, v);
}

params_origin_t params_boot(void)
{
    uint32_t raw[PARAMS_WORDS];
    uint32_t i;
    pstore_status_t st;
    for (i = 0u; i < PARAMS_COUNT; ++i) {
        g_values[i] = dflt(i);
    }
    memset(&g_store, 0, sizeof(g_store));
    g_pending = 0u;
    g_dirty = 0u;
    g_recent = 0u;
    g_idle_flush = 0u;
    g_was_idle = 1u;                       /* a boot: the thruster at neutral (arming) */
    g_t_write = 0u;
    g_coalesced = 0u;
#ifdef ABC_SIGNING
    g_sign_ts = 0u;
#endif
    st = pstore_load(&g_store, PARAMS_LAYOUT, raw, PARAMS_WORDS);
    g_origin = st == PSTORE_LOADED ? PARAMS_FROM_FLASH : st == PSTORE_BAD ? PARAMS_FALLBACK_CRC :
               st == PSTORE_OTHER_LAYOUT ? PARAMS_FALLBACK_LAYOUT : PARAMS_FROM_PROFILE;
    if (st == PSTORE_LOADED) {
#ifdef ABC_SIGNING
        g_sign_ts = (uint64_t)raw[PARAMS_COUNT] | (uint64_t)raw[PARAMS_COUNT + 1u] << 32;
#endif
        for (i = 0u; i < PARAMS_COUNT; ++i) {
            float v;
            memcpy(&v, &raw[i], sizeof(v));
            if (in_range(i, v)) {          /* a value the range of this build refuses keeps the profile's */
                g_values[i] = v;
            }
        }
        for (i = 0u; i < APP_PARAM_N; ++i) {  /* and so do values that together break a rule */
            if (!rules_ok(i, g_values[i])) {
                g_values[i] = dflt(i);
            }
        }
    }
    for (i = 0u; i < APP_PARAM_N; ++i) {
        apply(i, g_values[i]);
    }
    return g_origin;
}

void params_apply_controller(abc_state_t *ctl)
{
#if PARAMS_N_TUNABLE > 0
    uint32_t i;
    for (i = 0u; i < (uint32_t)PARAMS_N_TUNABLE; ++i) {
        if (abc_tunable_set(ctl, i, g_values[APP_PARAM_N + i]) != 0) {
            g_values[APP_PARAM_N + i] = abc_tunable_get(ctl, i);
        }
    }
#else
    (void)ctl;
#endif
}

static int store(int may_erase)
{
    uint32_t raw[PARAMS_WORDS];
    uint32_t i;
    int r;
    for (i = 0u; i < PARAMS_COUNT; ++i) {
        memcpy(&raw[i], &g_values[i], sizeof(raw[i]));
    }
#ifdef ABC_SIGNING
    raw[PARAMS_COUNT] = (uint32_t)g_sign_ts;
    raw[PARAMS_COUNT + 1u] = (uint32_t)(g_sign_ts >> 32);
#endif
    r = pstore_save(&g_store, PARAMS_LAYOUT, raw, PARAMS_WORDS, may_erase);
    g_pending = r == 1 ? 1u : 0u;
    if (r != 1) {                          /* written (or failed: kept in RAM, said once; not retried before the window) */
        g_dirty = 0u;
        g_idle_flush = 0u;
        g_recent = 1u;
        g_t_write = abc_hal_micros();
    }
    return r;
}

#ifdef ABC_SIGNING
uint64_t params_sign_ts(void)
{
    return g_sign_ts;
}

int params_sign_store(uint64_t ts, int may_erase)
{
    g_sign_ts = ts;
    return store(may_erase);
}
#endif

int params_check(uint32_t idx, float value)
{
    if (idx >= PARAMS_COUNT || !in_range(idx, value)) {
        return -1;
    }
    return (idx < APP_PARAM_N && !rules_ok(idx, value)) ? -1 : 0;
}

int params_set(abc_state_t *ctl, uint32_t idx, float value, int may_erase)
{
    if (idx >= PARAMS_COUNT || !in_range(idx, value)) {
        return -1;
    }
#if PARAMS_N_TUNABLE > 0
    if (idx >= APP_PARAM_N) {
        if (abc_tunable_set(ctl, idx - APP_PARAM_N, value) != 0) {
            return -1;
        }
    } else
#endif
    {
        if (!rules_ok(idx, value)) {
            return -1;
        }
        apply(idx, value);
    }
    (void)ctl;
    if (g_values[idx] != value) {
        g_values[idx] = value;
        g_dirty = 1u;
        if (!g_recent && !g_pending) {
            (void)store(may_erase);          /* the first change after a quiet window: its record at once */
        } else if (!g_pending) {
            g_coalesced += 1u;               /* held: the record written when the window ends (params_flush) */
        }
    }
    return 0;
}

float params_get(const abc_state_t *ctl, uint32_t idx)
{
#if PARAMS_N_TUNABLE > 0
    if (idx >= APP_PARAM_N && idx < PARAMS_COUNT) {
        return abc_tunable_get(ctl, idx - APP_PARAM_N);
    }
#endif
    (void)ctl;
    return idx < PARAMS_COUNT ? g_values[idx] : 0.0f;
}

const char *params_name(uint32_t idx)
{
#if PARAMS_N_TUNABLE > 0
    if (idx >= APP_PARAM_N && idx < PARAMS_COUNT) {
        return abc_tunables[idx - APP_PARAM_N].name;
    }
#endif
    return idx < APP_PARAM_N ? k_params[idx].name : (const char *)0;
}

int32_t params_find(const char *id)
{
    uint32_t i;
    for (i = 0u; i < PARAMS_COUNT; ++i) {
        if (strncmp(params_name(i), id, 16u) == 0) {
            return (int32_t)i;
        }
    }
    return -1;
}

void params_flush(int may_erase)
{
    const uint32_t now = abc_hal_micros();
    const uint32_t since = now - g_t_write;
    if (may_erase && !g_was_idle && g_dirty) {
        g_idle_flush = 1u;                       /* disarmed (or MANUAL, failsafe) with values waiting */
    }
    g_was_idle = may_erase ? 1u : 0u;
    if (g_recent && since >= PARAMS_WRITE_MIN_S * 1000000u) {
        g_recent = 0u;                           /* the window is over (polled every pass: no wrap of the clock) */
    }
    if (g_pending) {
        if (may_erase || pstore_erasing(&g_store)) {
            (void)store(may_erase);              /* an erase that runs is polled to its end, then the record */
        }
    } else if (g_dirty && (!g_recent || (g_idle_flush && since >= PARAMS_WRITE_IDLE_MIN_MS * 1000u))) {
        (void)store(may_erase);                  /* the values held by the window, or at disarm */
    }
}

uint32_t params_stat(int what)
{
    switch (what) {
    case PARAMS_STAT_WRITES: return g_store.writes;
    case PARAMS_STAT_ERASES: return g_store.erases;
    case PARAMS_STAT_ERRORS: return g_store.errors;
    case PARAMS_STAT_PENDING: return g_pending;
    case PARAMS_STAT_ORIGIN: return (uint32_t)g_origin;
    case PARAMS_STAT_SEQ: return g_store.seq;
    case PARAMS_STAT_COALESCED: return g_coalesced;
    case PARAMS_STAT_DIRTY: return g_dirty;
    default: return 0u;
    }
}
