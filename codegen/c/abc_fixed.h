/*
 * abc_fixed.h - fixed-point integer primitives for the abc-depth controller.
 *
 * The primitives are defined once here and once in codegen/fixedpoint.py;
 * keep them in step.  tests/codegen/test_fixed_primitives.py checks that the
 * two agree bit for bit (results and saturation counts).
 *
 * Self-contained C99 (only <stdint.h>), no floating point, no division
 * except in abcq_div_q, no reliance on implementation-defined right shifts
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

#endif /* ABC_FIXED_H */
