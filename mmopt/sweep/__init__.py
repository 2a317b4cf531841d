"""Batch parameter sweeps: sweep files, local or Dask execution, resumable Parquet results.

>>> import tempfile
>>> from mmopt.sweep import run_sweep
>>> with tempfile.TemporaryDirectory() as out:     # 30 cases of the paper's problem
...     frame = run_sweep("sweeps/escape_tolerance.toml", out, workers=1, progress=False,
...                       summary=False)
>>> len(frame), int(frame["completed"].sum())
(30, 18)

A sweep's folder holds its cases as Parquet chunks: :func:`read_results` reads them back,
and a sweep run again into the same folder runs only the cases it does not hold yet.
"""

from mmopt.sweep.run import run_chunk, run_sweep
from mmopt.sweep.spec import Axis, Sweep, load_sweep
from mmopt.sweep.store import read_results

__all__ = ["Axis", "Sweep", "load_sweep", "read_results", "run_chunk", "run_sweep"]
