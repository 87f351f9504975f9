"""Python reference of the fixed-point integer primitives.

The primitives are defined once here and once in ``codegen/c/abc_fixed.h``
(prefix ``abcq_``); keep them in step.  Both implementations must agree bit
for bit on every input inside the documented domain, and
``tests/codegen/test_fixed_primitives.py`` checks that they do.

Conventions
-----------
* Values are integers in the int32 range; intermediates are int64.  Python
  ints are unbounded, so every function checks that its operands lie in the
  C type's range and raises ``ValueError`` otherwise: a Python model that
  silently used a wider intermediate than the C code would hide an overflow
  (which would be undefined behaviour in C).
* Integer operands may be Python ints or numpy integers (anything accepted
  by :func:`operator.index`); floats are rejected with ``TypeError``.
* "Q(n)" means a real value ``v`` is stored as the integer ``round(v * 2**n)``.
* Saturation events are counted in a :class:`SatCounter` (the Python
  counterpart of the C ``uint32_t *sat``).  Pass ``None`` to not count
  (the C functions accept a null pointer with the same meaning).  Lists are
  not accepted.  The counter is incremented by exactly 1 per clamp and sticks
  at ``UINT32_MAX`` instead of wrapping, as in C.
"""

from __future__ import annotations

import functools
import math
import numbers
import operator
from dataclasses import dataclass
from fractions import Fraction
from typing import Sequence

import numpy as np

__all__ = [
    "INT32_MIN",
    "INT32_MAX",
    "INT64_MIN",
    "INT64_MAX",
    "UINT32_MAX",
    "UINT64_MAX",
    "SatCounter",
    "shr_floor",
    "shr_round",
    "sat32",
    "sat_range",
    "add_sat",
    "sub_sat",
    "mul_q",
    "div_q",
    "isqrt64",
    "interp_u",
    "exp_neg_table",
    "exp_neg_q",
    "exp_neg_max_error",
    "exp_neg_table_error",
    "QFormat",
    "format_for_range",
]

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
INT64_MIN = -(1 << 63)
INT64_MAX = (1 << 63) - 1
UINT32_MAX = (1 << 32) - 1
UINT64_MAX = (1 << 64) - 1

#: Largest shift count accepted by the shift primitives.
MAX_SHIFT = 62


# ---------------------------------------------------------------------------
# saturation counter and argument checks
# ---------------------------------------------------------------------------


@dataclass
class SatCounter:
    """Mutable saturation-event counter (mirror of the C ``uint32_t *sat``).

    Attributes
    ----------
    count : int
        Number of clamps seen so far, in ``0 .. UINT32_MAX``.  It never
        wraps: once it reaches ``UINT32_MAX`` it stays there, exactly like
        the C counter.
    """

    count: int = 0

    def __post_init__(self) -> None:
        self.count = operator.index(self.count)
        if not 0 <= self.count <= UINT32_MAX:
            raise ValueError(f"SatCounter.count={self.count} outside uint32 range")

    def bump(self) -> None:
        """Record one saturation event (sticky at ``UINT32_MAX``)."""
        if self.count < UINT32_MAX:
            self.count += 1

    def reset(self) -> None:
        """Set the count back to zero."""
        self.count = 0


def _check_sat(sat) -> None:
    if sat is not None and not isinstance(sat, SatCounter):
        raise TypeError(f"sat must be a SatCounter or None, got {type(sat).__name__}")


def _event(sat: SatCounter | None) -> None:
    if sat is not None:
        sat.bump()


def _int(value, lo: int, hi: int, name: str) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if not lo <= v <= hi:
        raise ValueError(f"{name}={v} outside [{lo}, {hi}]")
    return v


def _i32(value, name: str) -> int:
    return _int(value, INT32_MIN, INT32_MAX, name)


def _i64(value, name: str) -> int:
    return _int(value, INT64_MIN, INT64_MAX, name)


def _shift(value, name: str = "n") -> int:
    return _int(value, 0, MAX_SHIFT, name)


# ---------------------------------------------------------------------------
# shifts and saturation
# ---------------------------------------------------------------------------


def shr_floor(x: int, n: int) -> int:
    """Arithmetic right shift with floor semantics.

    Parameters
    ----------
    x : int
        int64 operand.
    n : int
        Shift count, ``0 <= n <= 62``.

    Returns
    -------
    int
        ``floor(x / 2**n)`` (int64).  Python's ``>>`` already floors; the C
        version uses ``x >= 0 ? x >> n : ~((~x) >> n)`` so it does not depend
        on the implementation-defined shift of negative values.
    """
    x = _i64(x, "x")
    n = _shift(n)
    return x >> n


def shr_round(x: int, n: int) -> int:
    """Right shift rounding half up (towards +inf).

    Parameters
    ----------
    x : int
        int64 operand.  Any int64 is accepted.
    n : int
        Shift count, ``0 <= n <= 62``.

    Returns
    -------
    int
        ``floor(x / 2**n + 1/2)``; ``x`` itself when ``n == 0``.

    Notes
    -----
    The textbook form ``shr_floor(x + 2**(n-1), n)`` overflows int64 when
    ``x > INT64_MAX - 2**(n-1)``.  Both implementations instead compute the
    equal value ``shr_floor(x, n) + bit(n-1) of x`` (two's complement), which
    never overflows, so the domain is the whole int64 range: callers need no
    guard.  (Proof: with ``x = q*2**n + r``, ``0 <= r < 2**n``, adding
    ``2**(n-1)`` carries into bit n exactly when ``r >= 2**(n-1)``, i.e.
    when bit n-1 of ``x`` is set.)
    """
    x = _i64(x, "x")
    n = _shift(n)
    if n == 0:
        return x
    t = x >> (n - 1)
    return (t >> 1) + (t & 1)


def sat32(x: int, sat: SatCounter | None = None) -> int:
    """Clamp an int64 to the int32 range.

    Parameters
    ----------
    x : int
        int64 value.
    sat : SatCounter or None
        Bumped once if ``x`` had to be clamped.

    Returns
    -------
    int
        ``min(max(x, INT32_MIN), INT32_MAX)``.
    """
    x = _i64(x, "x")
    _check_sat(sat)
    if x > INT32_MAX:
        _event(sat)
        return INT32_MAX
    if x < INT32_MIN:
        _event(sat)
        return INT32_MIN
    return x


def sat_range(x: int, lo: int, hi: int, sat: SatCounter | None = None) -> int:
    """Clamp an int64 to ``[lo, hi]``.

    Parameters
    ----------
    x : int
        int64 value.
    lo, hi : int
        int32 bounds with ``lo <= hi`` (``ValueError`` otherwise; the C
        version has this as a precondition).
    sat : SatCounter or None
        Bumped once if ``x`` had to be clamped.

    Returns
    -------
    int
        ``min(max(x, lo), hi)`` (int32).
    """
    x = _i64(x, "x")
    lo = _i32(lo, "lo")
    hi = _i32(hi, "hi")
    if lo > hi:
        raise ValueError(f"sat_range: lo={lo} > hi={hi}")
    _check_sat(sat)
    if x > hi:
        _event(sat)
        return hi
    if x < lo:
        _event(sat)
        return lo
    return x


def add_sat(a: int, b: int, sat: SatCounter | None = None) -> int:
    """Saturating int32 addition: ``sat32(a + b)`` with the sum in int64.

    Parameters
    ----------
    a, b : int
        int32 operands (same Q format; the result has that format).
    sat : SatCounter or None
        Bumped once on overflow.

    Returns
    -------
    int
        int32 sum, clamped.
    """
    return sat32(_i32(a, "a") + _i32(b, "b"), sat)


def sub_sat(a: int, b: int, sat: SatCounter | None = None) -> int:
    """Saturating int32 subtraction: ``sat32(a - b)`` with the difference in int64.

    Parameters
    ----------
    a, b : int
        int32 operands (same Q format; the result has that format).
    sat : SatCounter or None
        Bumped once on overflow.

    Returns
    -------
    int
        int32 difference, clamped.
    """
    return sat32(_i32(a, "a") - _i32(b, "b"), sat)


def mul_q(a: int, b: int, n: int, sat: SatCounter | None = None) -> int:
    """Fixed-point multiply: ``sat32(shr_round(a * b, n))``.

    Multiplying Q(p) by Q(q) and shifting by ``n`` gives Q(p + q - n).

    Parameters
    ----------
    a, b : int
        int32 operands.  The product fits int64 (``|a*b| <= 2**62``).
    n : int
        Shift count, ``0 <= n <= 62``.
    sat : SatCounter or None
        Bumped once if the rounded result does not fit int32.

    Returns
    -------
    int
        int32 product, rounded half up, clamped.
    """
    a = _i32(a, "a")
    b = _i32(b, "b")
    return sat32(shr_round(a * b, n), sat)


def div_q(num: int, den: int, n: int, sat: SatCounter | None = None) -> int:
    """Fixed-point divide: ``sat32(round_half_away(num * 2**n / den))``.

    Dividing Q(p) by Q(q) with shift ``n`` gives Q(p + n - q).

    Parameters
    ----------
    num : int
        int64 numerator.
    den : int
        int32 denominator.  Only ``den > 0`` is a real division; for
        ``den <= 0`` the result is 0 and one saturation event is counted
        (same in C).
    n : int
        Pre-shift of the numerator, ``0 <= n <= 62``.
    sat : SatCounter or None
        Bumped once when the quotient does not fit int32 or ``den <= 0``.

    Returns
    -------
    int
        int32 quotient, rounded half away from zero, clamped.

    Raises
    ------
    ValueError
        If ``|num| * 2**n >= 2**63`` (outside the domain; the C version has
        it as a precondition and would overflow).

    Notes
    -----
    Computed on magnitudes: ``q = (|num| * 2**n + den // 2) // den``, then
    the sign of ``num`` is reapplied.  For odd ``den`` no exact half can
    occur, so ``den // 2`` rounds correctly there too.
    """
    num = _i64(num, "num")
    den = _i32(den, "den")
    n = _shift(n)
    mag = abs(num) << n
    if mag > INT64_MAX:
        raise ValueError(f"div_q: |num|*2**n = |{num}|*2**{n} >= 2**63 (outside domain)")
    _check_sat(sat)
    if den <= 0:
        _event(sat)
        return 0
    q = (mag + (den >> 1)) // den
    return sat32(-q if num < 0 else q, sat)


def isqrt64(x: int) -> int:
    """Exact integer square root of a uint64.

    Parameters
    ----------
    x : int
        uint64 operand, ``0 <= x <= 2**64 - 1``.

    Returns
    -------
    int
        ``floor(sqrt(x))`` (fits uint32).

    Notes
    -----
    Same bit-by-bit algorithm as the C code: 32 fixed iterations, no
    division, no floating point (equal to :func:`math.isqrt`).
    """
    x = _int(x, 0, UINT64_MAX, "x")
    rem = x
    root = 0
    bit = 1 << 62
    for _ in range(32):
        trial = root + bit
        if rem >= trial:
            rem -= trial
            root = (root >> 1) + bit
        else:
            root >>= 1
        bit >>= 2
    return root


# ---------------------------------------------------------------------------
# table interpolation
# ---------------------------------------------------------------------------


def interp_u(table: Sequence[int], n_points: int, x: int, k: int) -> int:
    """Piecewise-linear lookup in a uniformly spaced table.

    Parameters
    ----------
    table : sequence of int
        int32 values; ``table[i]`` is the value at ``x = i * 2**k``.
    n_points : int
        Number of table entries used, ``1 <= n_points <= len(table)``.
    x : int
        int32 abscissa (same units as the breakpoints, i.e. LSB of the
        input Q format).
    k : int
        log2 of the breakpoint spacing, ``0 <= k <= 30``.

    Returns
    -------
    int
        ``table[0]`` for ``x < 0``; ``table[n_points-1]`` at and beyond the
        last breakpoint; otherwise, with ``i = x >> k`` and
        ``f = x & (2**k - 1)``,
        ``table[i] + shr_round((table[i+1] - table[i]) * f, k)``.
        The result always lies between ``table[i]`` and ``table[i+1]``, so
        it cannot overflow and there is no saturation counter.
    """
    n_points = operator.index(n_points)
    if not 1 <= n_points <= len(table):
        raise ValueError(f"interp_u: n_points={n_points} not in [1, len(table)={len(table)}]")
    x = _i32(x, "x")
    k = _int(k, 0, 30, "k")
    if x < 0:
        return _i32(table[0], "table[0]")
    i = x >> k
    if i >= n_points - 1:
        return _i32(table[n_points - 1], f"table[{n_points - 1}]")
    f = x & ((1 << k) - 1)
    t0 = _i32(table[i], f"table[{i}]")
    t1 = _i32(table[i + 1], f"table[{i + 1}]")
    return t0 + shr_round((t1 - t0) * f, k)


def _check_exp_params(frac_bits: int, k: int, n_points: int) -> tuple[int, int, int]:
    frac_bits = _int(frac_bits, 0, 30, "frac_bits")
    k = _int(k, 0, 30, "k")
    n_points = operator.index(n_points)
    if n_points < 2:
        raise ValueError(f"n_points={n_points} must be >= 2")
    last = (n_points - 1) << k
    if last > INT32_MAX:
        raise ValueError(
            f"last breakpoint (n_points-1)*2**k = {last} is not reachable by an int32 input"
        )
    return frac_bits, k, n_points


def exp_neg_table(frac_bits: int, k: int, n_points: int) -> tuple[int, ...]:
    """Table of ``exp(-x)`` for :func:`interp_u`.

    Parameters
    ----------
    frac_bits : int
        Fraction bits of both the input ``x`` and the output,
        ``0 <= frac_bits <= 30`` (``exp(0) = 2**frac_bits`` must fit int32).
    k : int
        Breakpoints are ``2**k`` input LSB apart, i.e.
        ``h = 2**k / 2**frac_bits`` in real units.
    n_points : int
        Number of breakpoints (>= 2); the last is at ``(n_points-1) * 2**k``
        and must be an int32.

    Returns
    -------
    tuple of int
        ``round(exp(-(i * 2**k) / 2**frac_bits) * 2**frac_bits)`` for
        ``i = 0 .. n_points-1`` (Q(frac_bits), round to nearest; the values
        are positive, so halves, which cannot occur except exactly, go up).
    """
    frac_bits, k, n_points = _check_exp_params(frac_bits, k, n_points)
    scale = float(1 << frac_bits)
    return tuple(
        int(math.floor(math.exp(-((i << k) / scale)) * scale + 0.5)) for i in range(n_points)
    )


def exp_neg_q(x: int, frac_bits: int, k: int, table: Sequence[int]) -> int:
    """``exp(-x)`` in Q(frac_bits) by interpolation in :func:`exp_neg_table`.

    Parameters
    ----------
    x : int
        int32 input in Q(frac_bits) (negative inputs return ``table[0]``,
        i.e. 1.0; inputs past the table return its last value).
    frac_bits : int
        Q format of input and output; must be the one the table was built
        with (checked via ``table[0] == 2**frac_bits``).
    k : int
        Breakpoint spacing exponent the table was built with.
    table : sequence of int
        Output of ``exp_neg_table(frac_bits, k, n_points)``.

    Returns
    -------
    int
        ``interp_u(table, len(table), x, k)``.
    """
    frac_bits = _int(frac_bits, 0, 30, "frac_bits")
    if len(table) == 0 or int(table[0]) != 1 << frac_bits:
        raise ValueError(f"table does not look like an exp_neg_table for frac_bits={frac_bits}")
    return interp_u(table, len(table), x, k)


#: Above this many input points exp_neg_max_error subsamples.
_DENSE_LIMIT = 1 << 21


def _interp_u_vec(table: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """Vectorised interp_u for non-negative x (same integer arithmetic)."""
    t = table.astype(np.int64)
    n_points = t.size
    i = x >> k
    f = x & ((1 << k) - 1)
    last = i >= n_points - 1
    ic = np.minimum(i, n_points - 2)
    prod = (t[ic + 1] - t[ic]) * f  # |.| < 2**62, fits int64
    if k == 0:
        r = prod
    else:
        s = prod >> (k - 1)  # numpy >> on int64 is floor, as shr_floor
        r = (s >> 1) + (s & 1)
    return np.where(last, t[-1], t[ic] + r)


def exp_neg_max_error(frac_bits: int, k: int, n_points: int) -> float:
    """Worst absolute error of the interpolated exp(-x) table, in real units.

    Parameters
    ----------
    frac_bits, k, n_points : int
        As for :func:`exp_neg_table`.

    Returns
    -------
    float
        ``max |exp_neg_q(x)/2**frac_bits - exp(-x/2**frac_bits)|`` over the
        inputs ``x`` in ``[0, (n_points-1) * 2**k]``.  Every integer input is
        evaluated when there are at most 2**21 of them; otherwise an evenly
        strided subset plus every breakpoint and every segment midpoint (so
        the result can then be a slight underestimate).  The interpolation
        is the exact integer arithmetic of :func:`interp_u` (vectorised).

    Notes
    -----
    A priori bound: ``h**2 / 8 * max|f''| + 1 LSB`` with
    ``h = 2**k / 2**frac_bits``, ``max|f''| = exp(0) = 1``; half an LSB comes
    from rounding the table, half from the rounding in ``interp_u``.
    """
    frac_bits, k, n_points = _check_exp_params(frac_bits, k, n_points)
    return exp_neg_table_error(exp_neg_table(frac_bits, k, n_points), frac_bits, k)


def exp_neg_table_error(table: Sequence[int], frac_bits: int, k: int) -> float:
    """Worst absolute error of :func:`interp_u` in a given exp(-x) table, in real units.

    Parameters
    ----------
    table : sequence of int
        Values in Q(frac_bits) at ``x = i * 2**k`` (any rounding of exp(-x):
        a table stored coarser and read shifted left is passed shifted).
    frac_bits, k : int
        The input's and output's fraction bits, and the breakpoint spacing.

    Returns
    -------
    float
        As :func:`exp_neg_max_error` over ``[0, last breakpoint]``; where the
        table ends at 0 (cut where exp(-x) rounds to 0), inputs past its end
        read 0 and ``exp(-last)`` is added for them.
    """
    return _table_error(tuple(int(v) for v in table), int(frac_bits), int(k))


@functools.lru_cache(maxsize=64)
def _table_error(table_t: tuple, frac_bits: int, k: int) -> float:
    table = np.asarray(table_t, dtype=np.int64)
    n_points = table.size
    last = (n_points - 1) << k
    if last + 1 <= _DENSE_LIMIT:
        x = np.arange(last + 1, dtype=np.int64)
    else:   # a repeated input does not change the maximum: no np.unique (seconds on 2^21 points)
        stride = -(-(last + 1) // _DENSE_LIMIT)
        pts = np.arange(n_points, dtype=np.int64) << k
        parts = [np.arange(0, last + 1, stride, dtype=np.int64), pts]
        if k > 0:
            parts.append(pts[:-1] + (1 << (k - 1)))
        x = np.concatenate(parts)
    y = _interp_u_vec(table, x, k)
    scale = float(1 << frac_bits)
    err = float(np.abs(y / scale - np.exp(-(x / scale))).max())
    if table[-1] == 0:
        err = max(err, math.exp(-last / scale))
    return err


# ---------------------------------------------------------------------------
# Q formats
# ---------------------------------------------------------------------------


def _to_fraction(x_real) -> Fraction:
    if isinstance(x_real, numbers.Rational):
        return Fraction(x_real)
    try:
        return Fraction(float(x_real))
    except (ValueError, OverflowError, TypeError):
        raise ValueError(f"value {x_real!r} is not a finite real number") from None


def _round_half_away(v: Fraction) -> int:
    m = math.floor(abs(v) + Fraction(1, 2))
    return -m if v < 0 else m


@dataclass(frozen=True)
class QFormat:
    """A signed int32 Q format for a real-valued signal.

    Parameters
    ----------
    frac_bits : int
        Number of fraction bits, ``0 <= frac_bits <= 31``; the stored integer
        is ``round(x_real * 2**frac_bits)``.
    lo, hi : float
        Real-valued design range of the signal (``lo <= hi``, finite).  It
        is documentation for code generation and is used by
        :meth:`fits_int32`; :meth:`to_int` does not clip to it.
    """

    frac_bits: int
    lo: float
    hi: float

    def __post_init__(self) -> None:
        _int(self.frac_bits, 0, 31, "frac_bits")
        lo = _to_fraction(self.lo)
        hi = _to_fraction(self.hi)
        if lo > hi:
            raise ValueError(f"QFormat: lo={self.lo!r} > hi={self.hi!r}")

    @property
    def lsb(self) -> float:
        """Real value of one integer step, ``2**-frac_bits``."""
        return 2.0 ** -self.frac_bits

    def to_int(self, x_real) -> int:
        """Quantise a real value: round half away from zero of ``x * 2**frac_bits``.

        Parameters
        ----------
        x_real : float or rational
            Real value (exactly converted; no float rounding of the scaling).

        Returns
        -------
        int
            The int32 code.

        Raises
        ------
        ValueError
            If the value is not finite or its code is outside int32; the
            message names the value.
        """
        v = _to_fraction(x_real) * (1 << self.frac_bits)
        q = _round_half_away(v)
        if not INT32_MIN <= q <= INT32_MAX:
            raise ValueError(
                f"value {x_real!r} -> code {q} does not fit int32 in Q{self.frac_bits}"
            )
        return q

    def to_real(self, i: int) -> float:
        """Real value of an int32 code, ``i * 2**-frac_bits`` (exact in float)."""
        return _i32(i, "i") / float(1 << self.frac_bits)

    def fits_int32(self) -> bool:
        """True if both ends of ``[lo, hi]`` quantise to int32 codes."""
        for v in (self.lo, self.hi):
            q = _round_half_away(_to_fraction(v) * (1 << self.frac_bits))
            if not INT32_MIN <= q <= INT32_MAX:
                return False
        return True


def format_for_range(
    lo: float, hi: float, margin: float = 1.0, min_frac: int = 0, max_frac: int = 30
) -> QFormat:
    """Choose the Q format with the most fraction bits that holds a range.

    Parameters
    ----------
    lo, hi : float
        Real-valued range, ``lo <= hi``, finite.
    margin : float
        Headroom factor >= 1 applied to ``max(|lo|, |hi|)``.
    min_frac, max_frac : int
        Search interval for the fraction bits, ``0 <= min_frac <= max_frac <= 31``.

    Returns
    -------
    QFormat
        ``QFormat(frac, lo, hi)`` with the largest ``frac`` in
        ``[min_frac, max_frac]`` such that ``M = max(|lo|, |hi|) * margin``
        satisfies ``M * 2**frac < 2**31 - 1/2``, i.e. ``M`` (and so every
        value of ``[-M, M]``) rounds to an int32 code.  This is the rule
        ``M * 2**frac < 2**31`` tightened by half an LSB so that
        :meth:`QFormat.to_int` can never raise on the range.  The test is
        done in exact rational arithmetic.

    Raises
    ------
    ValueError
        If no ``frac`` in the search interval works (the message names the
        range), or on invalid arguments.
    """
    flo = _to_fraction(lo)
    fhi = _to_fraction(hi)
    if flo > fhi:
        raise ValueError(f"format_for_range: lo={lo!r} > hi={hi!r}")
    fmargin = _to_fraction(margin)
    if fmargin < 1:
        raise ValueError(f"format_for_range: margin={margin!r} must be >= 1")
    min_frac = _int(min_frac, 0, 31, "min_frac")
    max_frac = _int(max_frac, 0, 31, "max_frac")
    if min_frac > max_frac:
        raise ValueError(f"format_for_range: min_frac={min_frac} > max_frac={max_frac}")
    big = max(abs(flo), abs(fhi)) * fmargin
    limit = Fraction(2 * (1 << 31) - 1, 2)  # 2**31 - 1/2
    for frac in range(max_frac, min_frac - 1, -1):
        if big * (1 << frac) < limit:
            return QFormat(frac, lo, hi)
    raise ValueError(
        f"range [{lo!r}, {hi!r}] (margin {margin!r}) does not fit int32 "
        f"with {min_frac} fraction bits"
    )


# ---------------------------------------------------------------------------------------------
# Run-time gains (docs/model.md, "Tunable gains"): float32 bit patterns, integer only; the same
# steps as abcq_f32_order, abcq_f32_in_box, abcq_rnd_u64 and abcq_gain in abc_fixed.h
# ---------------------------------------------------------------------------------------------
def f32_order(b: int) -> int:
    """The float32 with bits b as an integer that orders like the floats (-0 and +0 both 0)."""
    return -(b & 0x7FFFFFFF) if b & 0x80000000 else b


def f32_in_box(b: int, lo: int, hi: int) -> bool:
    """True when the float32 with bits b is finite and lo <= b <= hi (lo, hi: float32 bits)."""
    if b & 0x7F800000 == 0x7F800000:
        return False
    return f32_order(lo) <= f32_order(b) <= f32_order(hi)


def rnd_u64(a: int, n: int) -> int:
    """floor(a / 2^n + 1/2) for 0 < n <= 62 (a < 2^63), 0 for n > 62; a 2^-n for n <= 0, UINT64_MAX
    when that does not fit 64 bits (abcq_rnd_u64)."""
    if not 0 <= a < (2**63 if n > 0 else 2**64):
        raise OverflowError(f"rnd_u64: {a} outside its domain")
    if n > 62:
        return 0
    if n > 0:
        return (a + (1 << (n - 1))) >> n
    if a == 0:
        return 0
    if n < -62 or a > (UINT64_MAX >> -n):
        return UINT64_MAX
    return a << -n


def gain_q(bits: int, power: int, cq: int, fc: int, frac: int) -> int:
    """round(c v^p 2^frac) for the float32 v = |bits| and c = cq 2^-fc, as abcq_gain computes it."""
    e = (bits >> 23) & 0xFF
    m = bits & 0x7FFFFF
    x = -149
    if e:
        m |= 0x800000
        x = e - 150
    if power == 1:
        r = rnd_u64(m * cq, fc - x - frac)
    elif power == 2:
        r = rnd_u64(rnd_u64(m * m, 17) * cq, fc - 2 * x - 17 - frac)
    else:
        s = frac - fc - x
        if m == 0 or s < 0 or s > 32:
            return INT32_MAX
        r = ((cq << s) + (m >> 1)) // m
    return INT32_MAX if r > INT32_MAX else r


def factor_q(c: float) -> tuple[int, int]:
    """(cq, fc) with c = cq 2^-fc rounded, 2^30 <= cq < 2^31 (c > 0)."""
    from fractions import Fraction

    if not c > 0:
        raise ValueError(f"factor {c!r} must be > 0")
    v = Fraction(c)
    fc = 30 - (v.numerator.bit_length() - v.denominator.bit_length())
    while True:
        cq = int(v * 2**fc + Fraction(1, 2))
        if cq >= 2**31:
            fc -= 1
        elif cq < 2**30:
            fc += 1
        else:
            return cq, fc


def f32_bits_of(x: float) -> int:
    """The float32 bit pattern of x rounded to float32 (round to nearest even)."""
    import struct

    x = float(x)
    try:
        return struct.unpack("<I", struct.pack("<f", x))[0]
    except OverflowError:   # beyond float32: a C conversion gives +-inf
        return 0xFF800000 if x < 0 else 0x7F800000


def f32_value(bits: int) -> float:
    """The float32 with bit pattern `bits`, as a Python float (exact)."""
    import struct

    return struct.unpack("<f", struct.pack("<I", bits & 0xFFFFFFFF))[0]
