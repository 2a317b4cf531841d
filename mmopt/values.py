"""What counts as a number, a whole number and a flag where a value enters mmopt.

A value comes from a problem file (TOML's plain ``int``, ``float``, ``bool``), from Python
code, or from numpy (``np.float32(0.2)``, ``np.int64(3)``, ``np.True_``): the same value
is accepted, or refused, whatever its type. Booleans are not numbers here (``True`` is
no speed), and a number's magnitude is bounded by :data:`MAX_MAGNITUDE`.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

#: The largest magnitude a number a problem is made of may have (SI units). No length,
#: speed, gain or duration of this domain comes near it, and below it no product or square
#: the laws form overflows float64 (1e300 m/s, say, would).
MAX_MAGNITUDE = 1e9


def is_flag(value: object) -> bool:
    """Whether ``value`` is a boolean: Python's or numpy's."""
    return isinstance(value, bool | np.bool_)


def is_real(value: object) -> bool:
    """Whether ``value`` is a real number (Python's or numpy's int or float), not a flag."""
    return isinstance(value, numbers.Real) and not is_flag(value)


def is_whole(value: object) -> bool:
    """Whether ``value`` is an integer (Python's or numpy's), not a flag."""
    return isinstance(value, numbers.Integral) and not is_flag(value)


def is_plain_number(value: object) -> bool:
    """Whether ``value`` is a finite real number of magnitude at most :data:`MAX_MAGNITUDE`."""
    return is_real(value) and math.isfinite(value) and abs(value) <= MAX_MAGNITUDE  # type: ignore[arg-type]
