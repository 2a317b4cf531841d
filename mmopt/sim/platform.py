"""The mobile base: a holonomic point with optional velocity lag and acceleration limit."""

from __future__ import annotations

import numpy as np

from mmopt.geometry import FloatArray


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
    lag = np.asarray(lag, dtype=np.float64)
    accel = np.asarray(accel_max, dtype=np.float64)
    has_lag, has_accel = bool(np.any(lag > 0.0)), bool(np.any(accel > 0.0))
    if not has_lag and not has_accel:
        v1 = np.array(v_cmd, dtype=np.float64)
        return position + v1 * h, v1
    if has_lag:
        decay = np.exp(-h / lag)[..., None]
        v1 = v_cmd + (velocity - v_cmd) * decay
    else:
        v1 = np.array(v_cmd, dtype=np.float64)
    if has_accel:
        dv = v1 - velocity
        norm = np.hypot(dv[..., 0], dv[..., 1])
        room = accel * h
        over = norm > room
        scale = np.where(over, room / np.where(over, norm, 1.0), 1.0)[..., None]
        v1 = np.where(over[..., None], velocity + dv * scale, v1)
        return position + 0.5 * (velocity + v1) * h, v1
    lagv = lag[..., None]
    return position + v_cmd * h + (velocity - v_cmd) * lagv * (1.0 - decay), v1
