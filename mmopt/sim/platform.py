"""The mobile base: a holonomic point with optional velocity lag and acceleration limit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmopt.geometry import FloatArray


@dataclass(frozen=True)
class BaseStep:
    """The step of holonomic bases by ``h`` [s] under held commands, its constants worked
    out once (a closed loop takes thousands of steps of one ``h``); vectorised over cases.

    Build it with :meth:`of`; call it as :func:`base_step` without ``h``, lag and limit.
    """

    h: float
    lagv: FloatArray | None  # (..., 1) the lags, where any case has one
    decay: FloatArray | None  # (..., 1) exp(-h / lag)
    room: FloatArray | None  # (...) accel_max h, where any case has a limit

    @classmethod
    def of(
        cls, h: float, lag: FloatArray | float = 0.0, accel_max: FloatArray | float = 0.0
    ) -> BaseStep:
        """The step by ``h`` [s] with first-order lag ``lag`` [s] and acceleration limit
        ``accel_max`` [m/s^2] (each 0 for none, per case (...) or one for all; within one
        step every case has a lag, or none has, and likewise a limit)."""
        lag = np.asarray(lag, dtype=np.float64)
        accel = np.asarray(accel_max, dtype=np.float64)
        has_lag, has_accel = bool(np.any(lag > 0.0)), bool(np.any(accel > 0.0))
        return cls(
            h,
            lag[..., None] if has_lag else None,
            np.exp(-h / lag)[..., None] if has_lag else None,
            accel * h if has_accel else None,
        )

    def __call__(
        self, position: FloatArray, velocity: FloatArray, v_cmd: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``(position, velocity)`` (..., 2) [m], [m/s] after the step from ``position``,
        ``velocity`` under the commands ``v_cmd`` (..., 2) [m/s] (:func:`base_step`)."""
        h, decay, room = self.h, self.decay, self.room
        if decay is None and room is None:
            v1 = np.array(v_cmd, dtype=np.float64)
            return position + v1 * h, v1
        if decay is not None:
            v1 = v_cmd + (velocity - v_cmd) * decay
        else:
            v1 = np.array(v_cmd, dtype=np.float64)
        if room is not None:
            dv = v1 - velocity
            norm = np.hypot(dv[..., 0], dv[..., 1])
            over = norm > room
            scale = np.where(over, room / np.where(over, norm, 1.0), 1.0)[..., None]
            v1 = np.where(over[..., None], velocity + dv * scale, v1)
            return position + 0.5 * (velocity + v1) * h, v1
        return position + v_cmd * h + (velocity - v_cmd) * self.lagv * (1.0 - decay), v1


def base_step(
    position: FloatArray,
    velocity: FloatArray,
    v_cmd: FloatArray,
    h: float,
    lag: FloatArray | float = 0.0,
    accel_max: FloatArray | float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Advance holonomic bases by ``h`` [s] under held commands; vectorised over cases.

    Args:
        position, velocity: Now (..., 2) [m], [m/s].
        v_cmd: The commands (..., 2) [m/s].
        h: The step [s].
        lag: Time constant of a first-order lag from command to velocity [s] (...), 0 for
            none. Within one call every case has a lag, or none has.
        accel_max: Acceleration limit [m/s^2] (...), 0 for none; likewise all or none.

    Returns:
        ``(position, velocity)`` after the step. Exact without lag and limit (constant
        velocity) and with the lag alone (the exponential integrated exactly); with an
        acceleration limit the velocity change is clipped to ``accel_max h`` and the
        position advances by the trapezoid, exact for a constant acceleration.
    """
    return BaseStep.of(h, lag, accel_max)(position, velocity, v_cmd)
