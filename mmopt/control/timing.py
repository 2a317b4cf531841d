"""A controller's ticks timed where the loop calls them."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mmopt.control.base import Controller


class TickTimer:
    """The wall time of each of a controller's ticks, as the loop calls them (its batch
    forms: one call a tick for all the cases) [s]; put in place by :meth:`timing`."""

    def __init__(self) -> None:
        self.seconds: list[float] = []

    def timing(self, controller: Controller) -> Controller:
        """``controller`` with its ticks timed into :attr:`seconds` (itself, changed)."""
        for name in ("base_batch", "arm_batch"):
            fn = getattr(controller, name)

            def timed(*args: Any, _fn: Any = fn) -> Any:
                t0 = time.perf_counter()
                try:
                    return _fn(*args)
                finally:
                    self.seconds.append(time.perf_counter() - t0)

            setattr(controller, name, timed)
        return controller

    def summary(self) -> dict[str, float | None]:
        """The ticks' median and 99th percentile [ms] (None without a tick)."""
        if not self.seconds:
            return {"tick_median": None, "tick_p99": None}
        ms = 1e3 * np.asarray(self.seconds)
        return {"tick_median": float(np.median(ms)), "tick_p99": float(np.percentile(ms, 99))}
