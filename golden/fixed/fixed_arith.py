"""Exact NumPy int64 mirror of the fixed-point building blocks in ``hdl/arith.py``.

Every function is vectorised over arrays of integers, computes exactly with int64 (no
float result is ever returned; ``isqrt`` only uses a float as a first guess and corrects
it with integers), and is bit-for-bit what the matching Amaranth component produces:

=========================  =====================================================
``saturate(x, width)``     clip to the signed ``width``-bit range, flag clipping
``round_shift(x, shift)``  ``floor((x + 2**(shift-1)) / 2**shift)`` (half up)
``mul(a, b, shift, w)``    ``saturate(round_shift(a*b, shift), w)``  (``SatMul``)
``div(n, d, f, w)``        ``saturate(trunc((n << f) / d), w)``  (``PipelinedDivider``)
``isqrt(x, width)``        ``floor(sqrt(x))``, ``0 <= x < 2**width``  (``PipelinedSqrt``)
=========================  =====================================================

Inputs are checked: a non-integer array raises TypeError, a width or shift out of
range, or values that could overflow int64, raise ValueError.
"""
import numpy as np

__all__ = ["saturate", "round_shift", "mul", "div", "isqrt", "signed_range"]

_INT64_MAX = (1 << 63) - 1


def _check_int(name, value, lo, hi):
    """A Python/NumPy integer (not bool) ``value`` with ``lo <= value <= hi``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    value = int(value)
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], not {value}")
    return value


def _as_int64(name, x):
    """``x`` as an int64 array; TypeError unless its dtype is an integer one."""
    arr = np.asarray(x)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{name} must be an array of integers, not dtype {arr.dtype}")
    if arr.dtype == np.uint64 and arr.size and int(arr.max()) > _INT64_MAX:
        raise ValueError(f"{name} has values that do not fit int64")
    return arr.astype(np.int64)


def _max_abs(arr):
    """Largest magnitude in ``arr`` as a Python int (exact even for int64 min)."""
    if arr.size == 0:
        return 0
    return max(abs(int(arr.min())), abs(int(arr.max())))


def signed_range(width):
    """``(min, max)`` of a signed ``width``-bit integer, as Python ints."""
    width = _check_int("width", width, 1, 64)
    return -(1 << (width - 1)), (1 << (width - 1)) - 1


def saturate(x, width):
    """Clip ``x`` to the signed ``width``-bit range.

    Parameters
    ----------
    x : array_like of int
    width : int, 1..64

    Returns
    -------
    value : ndarray of int64
        ``x`` clipped to ``[-2**(width-1), 2**(width-1) - 1]``.
    ovf : ndarray of bool
        True where ``x`` was outside that range.
    """
    x = _as_int64("x", x)
    lo, hi = signed_range(width)
    ovf = (x < lo) | (x > hi)
    return np.clip(x, lo, hi).astype(np.int64), ovf


def round_shift(x, shift):
    """Arithmetic right shift by ``shift`` with round-half-up; ``shift == 0`` is identity.

    Equal to ``floor((x + 2**(shift-1)) / 2**shift)`` but computed as
    ``(x >> shift) + bit(shift-1) of x``, which cannot overflow int64.

    Parameters
    ----------
    x : array_like of int
    shift : int, 0..62

    Returns
    -------
    ndarray of int64
    """
    x = _as_int64("x", x)
    shift = _check_int("shift", shift, 0, 62)
    if shift == 0:
        return x.copy()
    return (x >> shift) + ((x >> (shift - 1)) & 1)


def mul(a, b, shift, width):
    """Rounded, saturated fixed-point product: ``saturate(round_shift(a*b, shift), width)``.

    Parameters
    ----------
    a, b : array_like of int (broadcast together)
        Their product must fit int64 (checked: ``max|a| * max|b| <= 2**62``).
    shift : int, 0..62
    width : int, 1..64

    Returns
    -------
    value : ndarray of int64
    ovf : ndarray of bool
    """
    a = _as_int64("a", a)
    b = _as_int64("b", b)
    shift = _check_int("shift", shift, 0, 62)
    width = _check_int("width", width, 1, 64)
    if _max_abs(a) * _max_abs(b) > (1 << 62):
        raise ValueError("a * b could overflow int64 (max|a| * max|b| > 2**62)")
    return saturate(round_shift(a * b, shift), width)


def div(num, den, frac_bits, width):
    """Fixed-point quotient ``trunc((num << frac_bits) / den)``, saturated to ``width``.

    The quotient is computed exactly with integers and truncated toward zero.
    Where ``den == 0`` the result saturates to the sign of ``num`` (the maximum when
    ``num >= 0``, the minimum otherwise) and is flagged.

    Parameters
    ----------
    num, den : array_like of int (broadcast together)
        ``max|num| << frac_bits`` and ``max|den|`` must be below ``2**62`` (checked).
    frac_bits : int, 0..62
    width : int, 1..64

    Returns
    -------
    value : ndarray of int64
    ovf : ndarray of bool
        True where the quotient saturated or ``den == 0``.
    """
    num = _as_int64("num", num)
    den = _as_int64("den", den)
    frac_bits = _check_int("frac_bits", frac_bits, 0, 62)
    width = _check_int("width", width, 1, 64)
    if _max_abs(num) << frac_bits >= (1 << 62):
        raise ValueError("num << frac_bits could overflow int64 (must be < 2**62)")
    if _max_abs(den) >= (1 << 62):
        raise ValueError("|den| must be < 2**62")
    num, den = np.broadcast_arrays(num, den)
    n = num << frac_bits
    dz = den == 0
    mag = np.abs(n) // np.where(dz, 1, np.abs(den))
    q = np.where((n < 0) != (den < 0), -mag, mag)
    value, ovf = saturate(q, width)
    lo, hi = signed_range(width)
    value = np.where(dz, np.where(num >= 0, hi, lo), value).astype(np.int64)
    return value, ovf | dz


def isqrt(x, width):
    """Exact ``floor(sqrt(x))`` of unsigned integers ``0 <= x < 2**width``.

    Parameters
    ----------
    x : array_like of int
    width : int, 1..62

    Returns
    -------
    ndarray of int64
    """
    x = _as_int64("x", x)
    width = _check_int("width", width, 1, 62)
    if x.size and (int(x.min()) < 0 or int(x.max()) >= (1 << width)):
        raise ValueError(f"x must be in [0, 2**{width}) for width={width}")
    r = np.floor(np.sqrt(x.astype(np.float64))).astype(np.int64)
    # The float guess is within a few units of the answer; correct it exactly.
    for _ in range(4):
        r = np.where(r * r > x, r - 1, r)
        r = np.where((r + 1) * (r + 1) <= x, r + 1, r)
    assert np.all(r * r <= x) and np.all((r + 1) * (r + 1) > x)
    return r
