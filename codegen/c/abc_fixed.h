/*
 * abc_fixed.h - fixed-point integer primitives for the abc-depth controller.
 *
 * The primitives are defined once here and once in codegen/fixedpoint.py;
 * keep them in step.  tests/codegen/test_fixed_primitives.py checks that the
 * two agree bit for bit (results and saturation counts).
 *
 * Self-contained C99 (only <stdint.h>), no floating point, no division
 * except in abcq_div_q and abcq_gain.  The portable form does not rely on
 * implementation-defined right shifts of negative values; the fast form (GCC; see
 * ABCQ_FAST below) relies on GCC's documented arithmetic shift.  Values are int32_t,
 * intermediates int64_t.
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

/* Two forms of the same primitives, equal bit for bit and in their saturation counts
 * (tests/codegen/test_fixed_primitives.py compiles and checks both):
 *  - the fast form under GCC >= 5 (the default there): `>>` of a negative int64 (GCC
 *    documents it as sign-extending, i.e. floor) and conversion to int32 modulo 2^32, the overflow
 *    builtins (`adds`/`subs` + one branch on the Cortex-M4's V flag), a one-compare range
 *    test before any clamp, the clamp itself out of line (cold: it never runs in a
 *    verified design, docs/fixed-point.md), and a square root started at the highest set bit;
 *  - the portable form (any other C99 compiler, or -DABCQ_PORTABLE): no shift of a negative
 *    value, no builtins. */
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 5 && !defined(ABCQ_PORTABLE)
#define ABCQ_FAST 1
#define ABCQ_LIKELY(c) __builtin_expect(!!(c), 1)
#define ABCQ_COLD static __attribute__((noinline, cold, unused))
#define ABCQ_OUTLINE static __attribute__((noinline, unused))
#else
#define ABCQ_FAST 0
#define ABCQ_LIKELY(c) (c)
#define ABCQ_COLD static inline
#endif

/* Unroll the loop that follows (GCC >= 8, any optimisation level; elsewhere nothing): the rule
   loops of the step are short and fixed. */
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 8
#define ABCQ_UNROLL _Pragma("GCC unroll 32")
#else
#define ABCQ_UNROLL
#endif

/* An int32 the compiler must treat as unknown from here on (GCC: an empty asm).  Where value-range
   propagation proves that an int64 product fits 32 bits, GCC may keep the 64-bit value and later
   multiply it as 64 x 64 bits (three multiplies) instead of 32 x 32 (one SMULL). */
#if defined(__GNUC__) && !defined(__clang__)
#define ABCQ_OPAQUE32(v) __asm__("" : "+r"(v))
#else
#define ABCQ_OPAQUE32(v) ((void)0)
#endif

/* Record one saturation event in *sat (null: ignored); sticky at UINT32_MAX. */
ABCQ_INLINE void abcq_sat_event(uint32_t *sat)
{
    if (sat != (uint32_t *)0 && *sat < UINT32_MAX) {
        *sat += 1u;
    }
}

/* floor(x / 2^n) for any int64 x, 0 <= n <= 62. */
ABCQ_INLINE int64_t abcq_shr_floor(int64_t x, int n)
{
#if ABCQ_FAST
    return x >> n; /* GCC: ">> acts on negative numbers by sign extension" (floor) */
#else
    return (x >= 0) ? (x >> n) : ~((~x) >> n); /* portable: no shift of negatives */
#endif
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

/* The clamp of a value outside int32 (out of line in the fast form): one event, and
   INT32_MIN when the value is negative, else INT32_MAX. */
ABCQ_COLD int32_t abcq_clamp_event(int negative, uint32_t *sat)
{
    abcq_sat_event(sat);
    return negative ? INT32_MIN : INT32_MAX;
}

/* Clamp x to [INT32_MIN, INT32_MAX], counting a clamp in *sat. */
ABCQ_INLINE int32_t abcq_sat32(int64_t x, uint32_t *sat)
{
#if ABCQ_FAST
    /* one compare: the high word equals the sign of the low word */
    if (ABCQ_LIKELY(x == (int64_t)(int32_t)x)) {
        return (int32_t)x;
    }
    return abcq_clamp_event(x < 0, sat);
#else
    if (x > (int64_t)INT32_MAX || x < (int64_t)INT32_MIN) {
        return abcq_clamp_event(x < 0, sat);
    }
    return (int32_t)x;
#endif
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
#if ABCQ_FAST
    int32_t r;
    if (ABCQ_LIKELY(!__builtin_add_overflow(a, b, &r))) {
        return r;
    }
    return abcq_clamp_event(a < 0, sat); /* both operands share the sign */
#else
    return abcq_sat32((int64_t)a + (int64_t)b, sat);
#endif
}

/* sat32(a - b) with the difference formed in int64. */
ABCQ_INLINE int32_t abcq_sub_sat(int32_t a, int32_t b, uint32_t *sat)
{
#if ABCQ_FAST
    int32_t r;
    if (ABCQ_LIKELY(!__builtin_sub_overflow(a, b, &r))) {
        return r;
    }
    return abcq_clamp_event(a < 0, sat); /* b has the other sign */
#else
    return abcq_sat32((int64_t)a - (int64_t)b, sat);
#endif
}

/* shr_round(p, n) for |p| <= 2^62 (a product of two int32), 0 <= n <= 62: the add of 2^(n-1)
   cannot overflow there (2^62 + 2^61 < 2^63), so it is one add and one shift. */
ABCQ_INLINE int64_t abcq_shr_round62(int64_t p, int n)
{
#if ABCQ_FAST
    if (n == 0) {
        return p;
    }
    return (p + ((int64_t)1 << (n - 1))) >> n;
#else
    return abcq_shr_round(p, n);
#endif
}

/* sat32(shr_round(a * b, n)); Q(p) * Q(q) >> n -> Q(p + q - n); 0 <= n <= 62.  For n >= 32 the
   result cannot clamp (|a b| <= 2^62, so |result| <= 2^30): the fast form skips the test. */
ABCQ_INLINE int32_t abcq_mul_q(int32_t a, int32_t b, int n, uint32_t *sat)
{
#if ABCQ_FAST
    int64_t p;
    int64_t r;
    if (n >= 32) {
        return (int32_t)abcq_shr_round62((int64_t)a * (int64_t)b, n);
    }
    /* p + 2^(n-1) and its shift have the same sign: the clamp's side is read from the
       multiply-accumulate's high word, nothing of the slow path is computed before the test */
    p = (int64_t)a * (int64_t)b + (n > 0 ? (int64_t)1 << (n - 1) : 0);
    r = p >> n;
    if (ABCQ_LIKELY(r == (int64_t)(int32_t)r)) {
        return (int32_t)r;
    }
    return abcq_clamp_event(p < 0, sat);
#else
    return abcq_sat32(abcq_shr_round62((int64_t)a * (int64_t)b, n), sat);
#endif
}

/* shr_round(a * b, n) where the caller has proved that the result fits int32 (the law language's
   analysis, codegen/law/fixed.py: a wrong proof shows as a lockstep difference in the value, the
   twin's Python integers not wrapping).  0 <= n <= 62. */
ABCQ_INLINE int32_t abcq_mul_q_fit(int32_t a, int32_t b, int n)
{
    return (int32_t)abcq_shr_round62((int64_t)a * (int64_t)b, n);
}

/* floor(x / 2^n + 1/2) for an int32 x, 0 <= n <= 62: shr_round in 32 bits (the result always
   fits int32; for n >= 32 it is 0). */
ABCQ_INLINE int32_t abcq_shr_round32(int32_t x, int n)
{
#if ABCQ_FAST
    int32_t t;
    if (n == 0) {
        return x;
    }
    if (n >= 32) {
        return 0; /* |x| 2^-n < 1/2 (x = -2^31, n = 32: exactly -1/2, rounded up to 0) */
    }
    t = x >> (n - 1);
    return (t >> 1) + (t & 1);
#else
    return (int32_t)abcq_shr_round(x, n);
#endif
}

#if ABCQ_FAST
/* floor((u1 2^32 + u0) / v) for u1 < v (so the quotient fits 32 bits): long division in two
   16-bit digits with 32-bit divisions (UDIV on the Cortex-M4), each digit estimated from the
   normalised divisor's top half and corrected at most twice (Knuth's algorithm D, in the form
   of Hacker's Delight 9-4, divlu).  Out of line: it serves several call sites. */
ABCQ_OUTLINE uint32_t abcq_divlu(uint32_t u1, uint32_t u0, uint32_t v)
{
    const uint32_t b = 65536u;
    uint32_t vn1, vn0, un32, un21, un10, un1, un0, q1, q0, rhat;
    int s = __builtin_clz(v);                    /* v > u1 >= 0, so v != 0 */
    v <<= s;
    vn1 = v >> 16;
    vn0 = v & 0xFFFFu;
    un32 = s == 0 ? u1 : (u1 << s) | (u0 >> (32 - s));
    un10 = u0 << s;
    un1 = un10 >> 16;
    un0 = un10 & 0xFFFFu;
    q1 = un32 / vn1;
    rhat = un32 - q1 * vn1;
    while (q1 >= b || q1 * vn0 > b * rhat + un1) {
        --q1;
        rhat += vn1;
        if (rhat >= b) {
            break;
        }
    }
    un21 = un32 * b + un1 - q1 * v;              /* modulo 2^32: the true value is < v */
    q0 = un21 / vn1;
    rhat = un21 - q0 * vn1;
    while (q0 >= b || q0 * vn0 > b * rhat + un0) {
        --q0;
        rhat += vn1;
        if (rhat >= b) {
            break;
        }
    }
    return q1 * b + q0;
}
#endif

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
    mag += (uint64_t)den >> 1;                   /* no wrap: < 2^63 + 2^30 */
#if ABCQ_FAST
    if ((mag >> 32) < (uint64_t)(uint32_t)den) {
        /* the quotient fits 32 bits: two 32-bit hardware divisions, not libgcc's 64-bit one */
        q = abcq_divlu((uint32_t)(mag >> 32), (uint32_t)mag, (uint32_t)den);
    } else {
        q = mag / (uint64_t)den;
    }
#else
    q = mag / (uint64_t)den;
#endif
    sq = (int64_t)q;                             /* q <= mag < 2^63 */
    return abcq_sat32((num < 0) ? -sq : sq, sat);
}

#if ABCQ_FAST
/* a / b in 32 bits (b != 0): one UDIV on the Cortex-M4 */
ABCQ_INLINE uint32_t abcq_udiv32(uint32_t a, uint32_t b)
{
    return a / b;
}

/* floor(sqrt(y)) for a uint32 y: Newton's iteration r <- (r + y / r) / 2 from above the root
   while it decreases (then r is the floor of the root; Hacker's Delight
   11-1).  32-bit hardware division (UDIV on the Cortex-M4). */
ABCQ_INLINE uint32_t abcq_isqrt32(uint32_t y)
{
    int k;
    uint32_t r;
    uint32_t t;
    if (y == 0u) {
        return 0u;
    }
    /* 2^(2k) <= y < 2^(2k+2): the tangent of sqrt at 2^(2k), y 2^-(k+1) + 2^(k-1), lies above the
       root (sqrt is concave) and within 25 % of it; rounded up by one, it is >= floor(sqrt(y)) */
    k = (31 - __builtin_clz(y)) >> 1;
    r = (y >> (k + 1)) + (((uint32_t)1 << k) >> 1) + 1u;
    for (;;) {
        t = (r + y / r) >> 1;
        if (t >= r) {
            return r;
        }
        r = t;
    }
}
#endif

/* floor(sqrt(x)) exactly for every uint64 x.  Portable form: bitwise, 32 fixed iterations.
   Fast form: for x >= 2^32, q = isqrt32(x >> 2m) with y = x >> 2m in [2^30, 2^32), r0 = q 2^m,
   one Newton step r1 = r0 + floor((x - r0^2) / (2 r0)) (= floor((r0 + x / r0) / 2) >= the
   root, and at most 2 above it since r0 is within 2^m of it), computed as
   floor(floor((x - r0^2) / 2^(m+1)) / q) in 32 bits, then down while r1^2 > x. */
ABCQ_INLINE uint32_t abcq_isqrt64(uint64_t x)
{
#if ABCQ_FAST
    int m;
    uint32_t q;
    uint64_t r0;
    uint64_t r1;
    if ((x >> 32) == 0u) {
        return abcq_isqrt32((uint32_t)x);
    }
    m = (33 - __builtin_clzll(x)) >> 1;               /* 1..16 */
    q = abcq_isqrt32((uint32_t)(x >> (2 * m)));      /* 2^15 <= q < 2^16 */
    r0 = (uint64_t)q << m;
    /* x - r0^2 < (2q + 2) 2^(2m), so the shifted remainder is < 2^32 */
    r1 = r0 + (uint64_t)abcq_udiv32((uint32_t)((x - r0 * r0) >> (m + 1)), q);
    if (r1 > (uint64_t)UINT32_MAX) {
        r1 = UINT32_MAX;                             /* the root of any uint64 is below 2^32 */
    }
    while (r1 * r1 > x) {
        --r1;
    }
    return (uint32_t)r1;
#else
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
#endif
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
    /* |d f| < 2^32 2^30 = 2^62; the result lies between table[i] and table[i+1], so the cast
       is exact */
    return (int32_t)((int64_t)table[i] + abcq_shr_round62(d * (int64_t)f, k));
}

/* abcq_interp_u on the table table[i] << s (table: uint16, s <= 15), for x >= 0 (precondition; the
   step's q = d^2 / 2 is): the table in half the flash, no test of the sign, the difference in
   int32 and a 32 x 32 -> 64-bit product.  The same result as abcq_interp_u on the shifted values. */
ABCQ_INLINE int32_t abcq_interp_u16(const uint16_t *table, int n_points, int32_t x, int k, int s)
{
    int32_t i;
    int32_t f;
    int32_t a;
    if (n_points < 1) {
        return 0;
    }
    i = x >> k;
    if (i >= n_points - 1) {
        return (int32_t)table[n_points - 1] << s;
    }
    f = x & (int32_t)(((int32_t)1 << k) - 1);
    a = (int32_t)table[i];
    /* shr_round(((b - a) << s) f, k) = shr_round((b - a) f, k - s) for s <= k */
    if (s <= k) {
        return (a << s) + (int32_t)abcq_shr_round62((int64_t)((int32_t)table[i + 1] - a) * (int64_t)f, k - s);
    }
    return (a << s) + (int32_t)abcq_shr_round62((int64_t)((int32_t)table[i + 1] - a) * (int64_t)f *
                                                ((int64_t)1 << s), k); /* |.| < 2^16 2^30 2^15 */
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
