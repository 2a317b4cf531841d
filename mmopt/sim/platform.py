"""The mobile base: a holonomic point with optional velocity lag and acceleration limit,
or a differential-drive base (a unicycle) driven at a point ahead of its axle."""

from __future__ import annotations

import math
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
        assert decay is not None and self.lagv is not None  # (no room: a lag is set)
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


@dataclass(frozen=True)
class UnicycleStep:
    """The step of differential-drive bases by ``h`` [s]; vectorised over cases.

    A unicycle (axle midpoint ``a``, heading ``theta``) moves only along its heading:
    ``a' = v (cos theta, sin theta)``, ``theta' = omega``. The laws command a planar
    velocity ``v_b`` of the point ``p = a + R(theta) lead`` at the offset ``lead = (l_x,
    l_y)`` in the base's frame (ahead of the axle by l_x > 0; the standard feedback
    linearisation): at every step the base's own controller turns it into wheel commands.
    With ``u = R(theta)^T v_b`` (the command in the base's frame), ``omega = u_y / l_x`` and
    ``v = u_x + omega l_y``, each clipped to its limit, under which ``p' = v_b`` exactly
    while no limit binds. The step integrates the unicycle exactly for the held
    ``(v, omega)`` (an arc), so the axle never moves sideways; ``p`` departs from ``v_b h``
    by O(h^2).
    """

    h: float
    lead: tuple[float, float]
    speed_max: float
    turn_max: float

    @classmethod
    def of(
        cls,
        h: float,
        lead: tuple[float, float],
        speed_max: float | None,
        turn_max: float | None,
    ) -> UnicycleStep:
        """The step by ``h`` [s] of bases driven at ``lead`` [m] (in the base's frame, from
        the axle midpoint; ``lead[0] > 0``), with the forward speed [m/s] and turn-rate
        [rad/s] limits (None: none)."""
        if not lead[0] > 0.0:
            raise ValueError(f"a driven point ahead of the axle (lead {lead})")
        return cls(
            h,
            (float(lead[0]), float(lead[1])),
            math.inf if speed_max is None else speed_max,
            math.inf if turn_max is None else turn_max,
        )

    def wheels(self, theta: FloatArray, v_cmd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(v, omega)`` (...) [m/s], [rad/s]: the unicycle's commands that move the driven
        point at ``v_cmd`` (..., 2) from headings ``theta`` (...), within the limits."""
        return self._wheels(np.cos(theta), np.sin(theta), v_cmd)

    def _wheels(
        self, c: FloatArray, s: FloatArray, v_cmd: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`wheels` from the headings' cosines ``c`` and sines ``s``."""
        u_x = c * v_cmd[..., 0] + s * v_cmd[..., 1]
        u_y = c * v_cmd[..., 1] - s * v_cmd[..., 0]
        omega = np.clip(u_y / self.lead[0], -self.turn_max, self.turn_max)
        v = np.clip(u_x + omega * self.lead[1], -self.speed_max, self.speed_max)
        return v, omega

    def _offset(self, c: FloatArray, s: FloatArray) -> FloatArray:
        """``R(theta) lead`` (..., 2) for headings with cosines ``c`` and sines ``s``."""
        l_x, l_y = self.lead
        return np.stack([c * l_x - s * l_y, s * l_x + c * l_y], axis=-1)

    def __call__(
        self, position: FloatArray, theta: FloatArray, v_cmd: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(position, theta, velocity)`` after the step: the driven points (..., 2) [m],
        the headings (...) [rad] and the axles' velocities (..., 2) [m/s] (along the new
        headings), from ``position``, ``theta`` under the commands ``v_cmd`` (..., 2)."""
        c0, s0 = np.cos(theta), np.sin(theta)
        v, omega = self._wheels(c0, s0, v_cmd)
        h = self.h
        turn = omega * h
        theta1 = theta + turn
        c1, s1 = np.cos(theta1), np.sin(theta1)
        # the arc's chord over the turn: v h (sin(turn)/turn) along the mean heading
        small = np.abs(turn) < 1e-8
        safe = np.where(small, 1.0, turn)
        along = v * h * np.where(small, 1.0 - turn**2 / 6.0, np.sin(turn) / safe)
        mid = theta + 0.5 * turn
        axle = position - self._offset(c0, s0)
        axle = axle + along[..., None] * np.stack([np.cos(mid), np.sin(mid)], axis=-1)
        return axle + self._offset(c1, s1), theta1, v[..., None] * np.stack([c1, s1], axis=-1)
