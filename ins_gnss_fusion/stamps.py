"""Float seconds and ``(sec, nanosec)`` stamps: the package's one rounding rule.

numpy only. ``sec = floor(t)``, ``nanosec = round((t - sec) * 1e9)`` (nearest nanosecond,
ties to even) with the carry into ``sec``, so ``0 <= nanosec < 1e9``; back,
``t = sec + nanosec * 1e-9``. The round trip is exact while a float holds nanoseconds
(``|t| < 2**23 s``, about 97 days: GPS time of week, bag-relative time).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["NS_PER_S", "stamps_from_seconds", "sec_to_sec_nsec", "seconds_from_stamps",
           "seconds_from_ns"]

#: Nanoseconds per second.
NS_PER_S = 1_000_000_000


def stamps_from_seconds(t):
    """Float seconds to ``(sec, nanosec)`` integer arrays.

    Parameters
    ----------
    t : array_like, shape (n,) or scalar
        Times, s; all finite.

    Returns
    -------
    sec, nanosec : ndarray of int64, the shape of ``t``

    Raises
    ------
    ValueError
        A time is not finite.
    """
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError("cannot stamp a non-finite time")
    sec = np.floor(t)
    nanosec = np.rint((t - sec) * 1e9).astype(np.int64)
    sec = sec.astype(np.int64)
    carry = nanosec >= NS_PER_S
    return sec + carry, nanosec - carry * NS_PER_S


def sec_to_sec_nsec(t):
    """One time (s) to ``(sec, nanosec)`` Python ints.

    :func:`stamps_from_seconds` for a scalar, in plain Python (the node stamps every output
    with it).
    """
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"cannot convert a non-finite time {t!r} to a stamp")
    sec = math.floor(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= NS_PER_S:
        sec += 1
        nanosec -= NS_PER_S
    return int(sec), nanosec


def seconds_from_stamps(sec, nanosec):
    """``sec + nanosec * 1e-9`` as float seconds (arrays or scalars)."""
    return np.asarray(sec, dtype=float) + np.asarray(nanosec, dtype=float) * 1e-9


def seconds_from_ns(stamp_ns):
    """Integer nanoseconds (a stamp's ``sec * 1e9 + nanosec``) to float seconds.

    The result is exactly :func:`seconds_from_stamps` of its two parts.
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    return seconds_from_stamps(stamp_ns // NS_PER_S, stamp_ns % NS_PER_S)
