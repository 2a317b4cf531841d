"""The record of a run: one row per arm tick, in SI units."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mmopt.io import written

#: The trace's columns, in order, with what each holds.
COLUMNS: dict[str, str] = {
    "t": "time [s]",
    "s": "path parameter",
    "sdot": "virtual-vehicle rate, eq. (10) [1/s]",
    "C": "coordination factor, eq. (12)",
    "dg_x": "desired gripper r_dg, x [m]",
    "dg_y": "desired gripper, y [m]",
    "dg_z": "desired gripper, z from the shoulder [m]",
    "g_x": "gripper r_g, x [m]",
    "g_y": "gripper, y [m]",
    "g_z": "gripper, z [m]",
    "b_x": "base r_b, x [m]",
    "b_y": "base, y [m]",
    "bhat_x": "base as odometry reports it, x [m]",
    "bhat_y": "base as odometry reports it, y [m]",
    "vb_x": "base command v_b, x [m/s]",
    "vb_y": "base command v_b, y [m/s]",
    "vba_x": "arm-coordination behaviour v_ba, x [m/s]",
    "vba_y": "arm-coordination behaviour v_ba, y [m/s]",
    "vbo_x": "obstacle behaviour v_bo, x [m/s]",
    "vbo_y": "obstacle behaviour v_bo, y [m/s]",
    "escape": "eq. (6) made the base command (1) or eq. (5) did (0)",
    "bv_x": "base velocity, x [m/s] (a differential base's axle)",
    "bv_y": "base velocity, y [m/s]",
    "err": "tracking error |r_dg - r_g| [m]",
    "err_seen": "tracking error as the controller sees it, |r_dgb(odometry) - r_gb| [m]",
    "clearance": "base centre to the nearest obstacle [m] (inf: none)",
    "b_theta": "base heading [rad] (a differential base's; a holonomic base keeps 0)",
}


@dataclass
class Trace:
    """A run's samples (``frame``, one row per arm tick) and what the run was.

    Attributes:
        frame: The samples, columns as :data:`COLUMNS`.
        info: The run's description: problem name, controller, rates, completion.
    """

    frame: pd.DataFrame
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame)

    def col(self, name: str) -> np.ndarray:
        """One column as a float64 array."""
        return self.frame[name].to_numpy(dtype=np.float64)

    def xyz(self, prefix: str) -> np.ndarray:
        """The columns ``prefix_x, prefix_y[, prefix_z]`` as an (n, 2 or 3) array."""
        names = [f"{prefix}_{a}" for a in "xyz" if f"{prefix}_{a}" in self.frame]
        return self.frame[names].to_numpy(dtype=np.float64)

    def max_lateral_speed(self) -> float | None:
        """The largest speed of the base across its heading [m/s], ``|-sin(b_theta) bv_x
        + cos(b_theta) bv_y|`` (a differential base's axle: 0 but for rounding); None for a
        trace of a holonomic base (``info["base"]``), whose heading means nothing."""
        if self.info.get("base") != "differential":
            return None
        theta, v = self.col("b_theta"), self.xyz("bv")
        return float(np.abs(-np.sin(theta) * v[:, 0] + np.cos(theta) * v[:, 1]).max())

    def to_parquet(self, path: str | Path) -> None:
        """Write the samples, with ``info`` in the file's metadata."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(self.frame, preserve_index=False)
        meta = dict(table.schema.metadata or {})
        meta[b"mmopt"] = json.dumps(self.info).encode()
        with written(Path(path)) as part:
            pq.write_table(table.replace_schema_metadata(meta), part)

    @classmethod
    def from_parquet(cls, path: str | Path) -> Trace:
        """Read a trace written by :meth:`to_parquet`."""
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(b"mmopt")
        if raw is None:  # written row group by row group: the file's own key-value metadata
            raw = (pq.ParquetFile(path).metadata.metadata or {}).get(b"mmopt", b"{}")
        return cls(table.to_pandas(), json.loads(raw))
