/*
 * abc_fixed.h - fixed-point integer primitives for the abc-depth controller.
 *
 * The primitives are defined once here and once in codegen/fixedpoint.py;
 * keep them in step.  tests/codegen/test_fixed_primitives.py checks that the
 * two agree bit for bit (results and saturation counts).
 *
 * Self-contained C99 (only <stdint.h>), no floating point, no division
 * except in abcq_div_q and abcq_gain, no reliance on implementation-defined right shifts
 * of negative values.  Values are int32_t, intermediates int64_t.
 *
 * Saturation counter: every function that can clamp takes `uint32_t *sat`;
 * it is incremented by 1 per clamp and sticks at UINT32_MAX (never wraps).
 * A null pointer means "do not count".
 *
 * Shift counts n are 0..62 (precondition, not checked).
 */
#ifndef ABC_FIXED_H
#define ABC_FIXED_H

#include <stdint.h>

/* Small primitives: force inlining where the compiler allows it (-Os would keep them out of
 * line, and the call overhead is about half of a controller step on a Cortex-M4). */
#if defined(__GNUC__)
#define ABCQ_INLINE static inline __attribute__((always_inline))
#else
#define ABCQ_INLINE static inline
#endif

/* Record one saturation event in *sat (null: ignored); sticky at UINT32_MAX. */
ABCQ_INLINE void abcq_sat_event(uint32_t *sat)
{
    if (sat != (uint32_t *)0 && *sat < UINT32_MAX) {
        *sat += 1u;
    }
}

/* floor(x / 2^n) for any int64 x, 0 <= n <= 62; portable (no shift of negatives). */
ABCQ_INLINE int64_t abcq_shr_floor(int64_t x, int n)
{
    return (x >= 0) ? (x >> n) : ~((~x) >> n);
}

/* floor(x / 2^n + 1/2) (round half up) for any int64 x, 0 <= n <= 62; never overflows. */
ABCQ_INLINE int64_t abcq_shr_round(int64_t x, int n)
{
    int64_t t;
    if (n == 0) {
        return x;
    }
    /* == shr_floor(x + 2^(n-1), n) without the overflowing add:
       floor(x / 2^n) plus bit n-1 of x. */
    t = abcq_shr_floor(x, n - 1);
    return abcq_shr_floor(t, 1) + (t & 1);
}

/* Clamp x to [INT32_MIN, INT32_MAX], counting a clamp in *sat. */
ABCQ_INLINE int32_t abcq_sat32(int64_t x, uint32_t *sat)
{
    if (x > (int64_t)INT32_MAX) {
        abcq_sat_event(sat);
        return INT32_MAX;
    }
    if (x < (int64_t)INT32_MIN) {
        abcq_sat_event(sat);
        return INT32_MIN;
    }
    return (int32_t)x;
}

/* Clamp x to [lo, hi] (precondition lo <= hi), counting a clamp in *sat. */
ABCQ_INLINE int32_t abcq_sat_range(int64_t x, int32_t lo, int32_t hi, uint32_t *sat)
{
    if (x > (int64_t)hi) {
        abcq_sat_event(sat);
        return hi;
    }
    if (x < (int64_t)lo) {
        abcq_sat_event(sat);
        return lo;
    }
    return (int32_t)x;
}

/* sat32(a + b) with the sum formed in int64. */
ABCQ_INLINE int32_t abcq_add_sat(int32_t a, int32_t b, uint32_t *sat)
{
    return abcq_sat32((int64_t)a + (int64_t)b, sat);
}

/* sat32(a - b) with the difference formed in int64. */
ABCQ_INLINE int32_t abcq_sub_sat(int32_t a, int32_t b, uint32_t *sat)
{
    return abcq_sat32((int64_t)a - (int64_t)b, sat);
}

/* sat32(shr_round(a * b, n)); Q(p) * Q(q) >> n -> Q(p + q - n); 0 <= n <= 62. */
ABCQ_INLINE int32_t abcq_mul_q(int32_t a, int32_t b, int n, uint32_t *sat)
{
    return abcq_sat32(abcq_shr_round((int64_t)a * (int64_t)b, n), sat);
}

/* sat32(round_half_away(num * 2^n / den)) for den > 0 and |num| * 2^n < 2^63
   (precondition); den <= 0 returns 0 and counts one sat event. */
ABCQ_INLINE int32_t abcq_div_q(int64_t num, int32_t den, int n, uint32_t *sat)
{
    uint64_t mag;
    uint64_t q;
    int64_t sq;
    if (den <= 0) {
        abcq_sat_event(sat);
        return 0;
    }
    /* |num| without negating INT64_MIN (which is outside the domain anyway). */
    mag = (num < 0) ? (uint64_t)(-(num + 1)) + 1u : (uint64_t)num;
    mag <<= n;                                   /* < 2^63 by precondition */
    q = (mag + ((uint64_t)den >> 1)) / (uint64_t)den; /* no wrap: < 2^63 + 2^30 */
    sq = (int64_t)q;                             /* q <= mag < 2^63 */
    return abcq_sat32((num < 0) ? -sq : sq, sat);
}

/* floor(sqrt(x)) exactly for every uint64 x; bitwise, 32 fixed iterations. */
ABCQ_INLINE uint32_t abcq_isqrt64(uint64_t x)
{
    uint64_t rem = x;
    uint64_t root = 0u;
    uint64_t bit = (uint64_t)1 << 62;
    int i;
    for (i = 0; i < 32; ++i) {
        uint64_t trial = root + bit;
        if (rem >= trial) {
            rem -= trial;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    return (uint32_t)root;
}

/* Linear interpolation in table[0..n_points-1] sampled at x = i * 2^k (0 <= k <= 30):
   x < 0 -> table[0]; x >= last point -> table[n_points-1]; n_points < 1 -> 0. */
ABCQ_INLINE int32_t abcq_interp_u(const int32_t *table, int n_points, int32_t x, int k)
{
    int32_t i;
    int32_t f;
    int64_t d;
    if (n_points < 1) {
        return 0;
    }
    if (x < 0) {
        return table[0];
    }
    i = x >> k;
    if (i >= n_points - 1) {
        return table[n_points - 1];
    }
    f = x & (int32_t)(((int32_t)1 << k) - 1);
    d = (int64_t)table[i + 1] - (int64_t)table[i];
    /* result lies between table[i] and table[i+1], so the cast is exact */
    return (int32_t)((int64_t)table[i] + abcq_shr_round(d * (int64_t)f, k));
}

/* ---- run-time gains (docs/model.md, "Tunable gains"): float32 bit patterns, integer only ---- */

/* The float32 with bits b as a signed integer that orders like the floats (-0 and +0 both 0). */
ABCQ_INLINE int64_t abcq_f32_order(uint32_t b)
{
    return (b & 0x80000000u) != 0u ? -(int64_t)(b & 0x7FFFFFFFu) : (int64_t)b;
}

/* 1 when the float32 with bits b is finite and lo <= b <= hi (lo, hi: finite float32 bits), else 0. */
ABCQ_INLINE int abcq_f32_in_box(uint32_t b, uint32_t lo, uint32_t hi)
{
    if ((b & 0x7F800000u) == 0x7F800000u) {
        return 0; /* inf or NaN */
    }
    return abcq_f32_order(lo) <= abcq_f32_order(b) && abcq_f32_order(b) <= abcq_f32_order(hi);
}

/* floor(a / 2^n + 1/2) for 0 < n <= 62 (a < 2^63), 0 for n > 62; a 2^-n for n <= 0, UINT64_MAX when
 * that does not fit 64 bits. */
ABCQ_INLINE uint64_t abcq_rnd_u64(uint64_t a, int n)
{
    if (n > 62) {
        return 0u;
    }
    if (n > 0) {
        return (a + ((uint64_t)1 << (n - 1))) >> n;
    }
    if (a == 0u) {
        return 0u;
    }
    if (n < -62 || a > (UINT64_MAX >> (-n))) {
        return UINT64_MAX;
    }
    return a << (-n);
}

/* round(c v^p 2^frac) for the float32 v = |bits| = m 2^x (m < 2^24), c = cq 2^-fc (cq < 2^31),
 * p = 1, 2 or -1; integer only, the same steps as codegen/fixedpoint.py gain_q.  p = 2 rounds
 * m^2 to 2^17 first (so that m^2 cq fits 64 bits); p = -1 needs 0 <= frac - fc - x <= 32 and
 * v > 0 (else INT32_MAX).  A result above INT32_MAX is INT32_MAX (the design keeps every
 * accepted gain below it). */
static inline int32_t abcq_gain(uint32_t bits, int power, uint32_t cq, int fc, int frac)
{
    uint32_t e = (bits >> 23) & 0xFFu;
    uint64_t m = (uint64_t)(bits & 0x7FFFFFu);
    uint64_t r;
    int x = -149;
    if (e != 0u) {
        m |= 0x800000u;
        x = (int)e - 150;
    }
    if (power == 1) {
        r = abcq_rnd_u64(m * cq, fc - x - frac);
    } else if (power == 2) {
        r = abcq_rnd_u64(abcq_rnd_u64(m * m, 17) * cq, fc - 2 * x - 17 - frac);
    } else {
        int s = frac - fc - x;
        if (m == 0u || s < 0 || s > 32) {
            return INT32_MAX;
        }
        r = (((uint64_t)cq << s) + (m >> 1)) / m;
    }
    return r > (uint64_t)INT32_MAX ? INT32_MAX : (int32_t)r;
}

#endif /* ABC_FIXED_H */
