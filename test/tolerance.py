"""Comparisons of computed figures with committed ones, to a tolerance that says what matters.

Another CPU or BLAS changes the last digits of a sum or a factorization: a committed file
of figures is compared to 1e-9 relative, never bit for bit (text outside the numbers must
be equal)."""
import math
import re

#: relative tolerance of a figure against its committed copy
REL = 1e-9

_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def close(a, b, rel=REL, abs_tol=0.0):
    """Whether two values (numbers, strings, or nested lists, tuples and dicts of them)
    agree: numbers to ``rel`` relative (and ``abs_tol``), everything else exactly."""
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return math.isclose(a, b, rel_tol=rel, abs_tol=abs_tol)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(close(a[k], b[k], rel, abs_tol) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(close(x, y, rel, abs_tol) for x, y in zip(a, b))
    return a == b


def differences(a, b, rel=REL, path=""):
    """The paths at which ``a`` and ``b`` disagree (:func:`close`), for a readable failure."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}: only on one side" for k in a.keys() ^ b.keys()]
        for k in a.keys() & b.keys():
            out += differences(a[k], b[k], rel, f"{path}.{k}")
        return out
    return [] if close(a, b, rel) else [f"{path}: {a!r} != {b!r}"]


def text_close(a, b, rel=REL):
    """Whether two texts are equal but for the last digits of their numbers."""
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    if _NUMBER.sub("#", a) != _NUMBER.sub("#", b) or len(na) != len(nb):
        return False
    return all(x == y or math.isclose(float(x), float(y), rel_tol=rel)
               for x, y in zip(na, nb))
