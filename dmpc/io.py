"""Saving and loading results as data plus JSON metadata.

Layout of a saved result directory::

    DIR/
      meta.json          # {"kind": ..., "meta": {...}, "versions": {...}, "seed": ..., "arrays": {...}}
      <array>.csv        # one file per array, long format (or .parquet with pyarrow)

Arrays of any rank are stored in long format: one column per axis index and a
``value`` column, so they stay readable by pandas, R or a spreadsheet and are
reshaped exactly on load.
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ParameterError

_PACKAGES = ("dmpc", "numpy", "scipy", "osqp", "qpsolvers", "daqp", "casadi", "eclipse-zenoh")


def versions() -> dict[str, str]:
    """Return the Python version and the versions of the relevant installed packages."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and paths to JSON-serialisable values."""
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        v = float(value)
        return v if np.isfinite(v) else str(v)
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)


def restore_nonfinite(value: Any) -> Any:
    """Inverse of :func:`to_jsonable` for non-finite floats: ``"inf"``, ``"-inf"``, ``"nan"`` back to floats."""
    if isinstance(value, str) and value in ("inf", "-inf", "nan"):
        return float(value)
    if isinstance(value, dict):
        return {k: restore_nonfinite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [restore_nonfinite(v) for v in value]
    return value


def _parquet_available() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def save_arrays(
    path: str | Path,
    arrays: Mapping[str, np.ndarray],
    *,
    kind: str,
    meta: Mapping[str, Any],
    seed: int | None = None,
    fmt: str = "csv",
) -> Path:
    """Write ``arrays`` and ``meta`` to directory ``path``.

    Parameters
    ----------
    path : str or Path
        Output directory (created if missing).
    arrays : mapping of str to numpy.ndarray
        Arrays to store; any rank, numeric or string.
    kind : str
        Name of the result class, used by loaders to rebuild the object.
    meta : mapping
        Every parameter of the run; stored in ``meta.json``.
    seed : int, optional
        Random seed of the run.
    fmt : {"csv", "parquet"}
        Table format; ``"parquet"`` needs the ``parquet`` extra.

    Returns
    -------
    Path
        The directory written.
    """
    if fmt not in ("csv", "parquet"):
        raise ParameterError(f"fmt must be 'csv' or 'parquet', got {fmt!r}")
    if fmt == "parquet" and not _parquet_available():
        raise ParameterError("fmt='parquet' needs pyarrow: pip install 'dmpc[parquet]'")
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    index: dict[str, Any] = {}
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        index[name] = {"shape": list(arr.shape), "dtype": str(arr.dtype), "file": f"{name}.{fmt}"}
        grid = np.indices(arr.shape).reshape(arr.ndim, -1) if arr.ndim else np.zeros((0, 1), dtype=int)
        flat = arr.reshape(-1)
        columns = [f"axis{d}" for d in range(arr.ndim)] + ["value"]
        if fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            data = {c: grid[d] for d, c in enumerate(columns[:-1])}
            data["value"] = flat
            pq.write_table(pa.table(data), out / f"{name}.parquet")
        else:
            with open(out / f"{name}.csv", "w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(columns)
                values = [repr(float(v)) if arr.dtype.kind in "fc" else str(v) for v in flat]
                writer.writerows(zip(*grid, values) if arr.ndim else [[v] for v in values])
    doc = {"kind": kind, "meta": to_jsonable(meta), "versions": versions(), "seed": seed, "arrays": index}
    (out / "meta.json").write_text(json.dumps(doc, indent=2))
    return out


def load_arrays(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a directory written by :func:`save_arrays`.

    Returns
    -------
    arrays : dict of str to numpy.ndarray
        The arrays, with their original shapes and dtypes.
    doc : dict
        The parsed ``meta.json`` (keys ``kind``, ``meta``, ``versions``, ``seed``); non-finite
        floats in ``meta`` (stored as ``"inf"``, ``"-inf"``, ``"nan"``) are restored.
    """
    root = Path(path)
    doc = json.loads((root / "meta.json").read_text())
    doc["meta"] = restore_nonfinite(doc.get("meta", {}))
    arrays: dict[str, np.ndarray] = {}
    for name, info in doc["arrays"].items():
        shape = tuple(info["shape"])
        dtype = np.dtype(info["dtype"])
        file = root / info["file"]
        if file.suffix == ".parquet":
            import pyarrow.parquet as pq

            values = np.asarray(pq.read_table(file).column("value").to_numpy())
        else:
            with open(file, newline="") as fh:
                rows = list(csv.reader(fh))[1:]
            values = np.array([r[-1] for r in rows])
        if dtype.kind in "fciub":
            values = values.astype(float).astype(dtype) if dtype.kind != "b" else (values == "True")
        arrays[name] = values.astype(dtype).reshape(shape)
    return arrays, doc
