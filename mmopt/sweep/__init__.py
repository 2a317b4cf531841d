"""Batch parameter sweeps: sweep files, local or Dask execution, resumable Parquet results.

>>> from mmopt.sweep import run_sweep
>>> frame = run_sweep("sweeps/gamma_vmax.toml")        # doctest: +SKIP
"""

from mmopt.sweep.run import run_chunk, run_sweep
from mmopt.sweep.spec import Axis, Sweep, load_sweep
from mmopt.sweep.store import read_results

__all__ = ["Axis", "Sweep", "load_sweep", "read_results", "run_chunk", "run_sweep"]
