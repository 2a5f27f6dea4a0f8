"""Angles: the one wrapping convention of swarmnet, (-pi, pi] rad, for floats and arrays."""

from __future__ import annotations

import math
from typing import overload, TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
_Array = TypeVar('_Array', bound=np.ndarray)


@overload
def wrap_angle(angle: float) -> float: ...


@overload
def wrap_angle(angle: _Array) -> _Array: ...


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle, or every angle of an array, to (-pi, pi] rad.

    ``atan2``'s range: pi stays pi and -pi becomes pi. A float gives a float, an array an
    array of the same shape.
    """
    if isinstance(angle, np.ndarray):
        wrapped = np.pi - np.mod(np.pi - angle, 2.0 * np.pi)
        # mod may round a tiny negative up to exactly 2 pi, which would give -pi.
        return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)
    wrapped_float = math.pi - (math.pi - float(angle)) % (2.0 * math.pi)
    return wrapped_float + 2.0 * math.pi if wrapped_float <= -math.pi else wrapped_float
