"""Saving and loading results as labelled tables plus JSON metadata, atomically and checked on load.

Layout of a saved result directory::

    DIR/
      meta.json          # kind, meta, versions, seed, and per array: file, shape, dtype, columns, SHA-256
      <array>.csv        # one labelled table per array (or .parquet with pyarrow)

Each table has one row per sample (and agent): index columns first (``t``, the
sample or step start time in seconds; ``agent``), then one named column per
component (``p_1``, ``v_1``, ...), so a table reads in pandas, R or a
spreadsheet without the metadata.  Floats are written with ``repr`` (exact
round trip).

Saving is atomic: the result is written to a sibling temporary directory,
flushed to the disk, then put in place in one step (a rename that cannot
replace a directory for a new target; an atomic exchange of the two
directories, ``renameat2(RENAME_EXCHANGE)``, when overwriting), so an
interrupted save leaves an older result untouched.  The rules:

- an existing result is replaced only with ``overwrite=True``, and files that
  are not a saved result (no ``meta.json``) never are;
- of concurrent saves into one directory exactly one wins: each holds an
  exclusive ``flock`` of ``.NAME.lock`` beside the target while it checks and
  installs (the kernel releases it if the process dies), and a save that
  finds it held is refused at once with :class:`SaveConflictError`;
- a symbolic link is followed as ``open()`` follows it: the directory it
  points to is written (a dangling link creates it), a link loop is refused;
  nothing is left beside the link or the target;
- every operating-system error (permissions, a full disk) is a
  :class:`ResultFileError` naming the target, and nothing there changed.

Loading checks the SHA-256 of every table and of the metadata itself, the
table's columns and index values against the metadata, and the array shapes
and dtypes; any mismatch, and any file that does not parse, raises
:class:`ResultFileError` naming the file: a load returns the exact saved
arrays or raises.  A load that meets a save replacing the directory while it
reads (the files of two results) reads the new one again (for up to five seconds).
"""

from __future__ import annotations

import csv
import ctypes
import errno
import functools
import glob
import hashlib
import importlib.metadata
import io
import json
import math
import os
import platform
import shutil
import sys
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ParameterError, ParameterTypeError, ResultFileError, SaveConflictError
from .validation import choice

__all__ = [
    "FORMAT",
    "Labels",
    "ResultFileError",
    "SaveConflictError",
    "load_arrays",
    "save_arrays",
    "to_jsonable",
    "versions",
]

#: Version of the on-disk layout; older layouts are refused with a clear message.
FORMAT = 2
_PACKAGES = ("dmpc", "numpy", "scipy", "osqp", "qpsolvers", "daqp", "casadi", "eclipse-zenoh")


@dataclass(frozen=True)
class Labels:
    """How an array of shape ``(*index_sizes, *component_shape)`` becomes a table.

    Attributes
    ----------
    index : sequence of (str, numpy.ndarray)
        One ``(column name, values)`` per leading axis (``("t", times)``, ``("agent", ids)``).
    columns : sequence of str
        Names of the remaining (flattened) components; one column named after the array when empty.
    """

    index: tuple[tuple[str, np.ndarray], ...] = ()
    columns: tuple[str, ...] = field(default_factory=tuple)


def versions() -> dict[str, str]:
    """Return the Python version and the versions of the relevant installed packages."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and paths to JSON-serialisable values (non-finite floats as strings)."""
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else str(v)
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (str, int)) or value is None:
        return value
    return repr(value)


#: How :func:`to_jsonable` writes the non-finite floats.
_NONFINITE_TEXT = ("inf", "-inf", "nan")


def restore_nonfinite(value: Any, keep: frozenset[tuple[Any, ...]] = frozenset(), path: tuple[Any, ...] = ()) -> Any:
    """Inverse of :func:`to_jsonable` for non-finite floats: ``"inf"``, ``"-inf"``, ``"nan"`` back to floats.

    ``keep`` lists the paths (keys and list indices from ``value``) of strings that were strings.
    """
    if isinstance(value, str) and value in _NONFINITE_TEXT and path not in keep:
        return float(value)
    if isinstance(value, dict):
        return {k: restore_nonfinite(v, keep, (*path, k)) for k, v in value.items()}
    if isinstance(value, list):
        return [restore_nonfinite(v, keep, (*path, i)) for i, v in enumerate(value)]
    return value


def _literal_strings(value: Any, path: tuple[Any, ...] = ()) -> list[list[Any]]:
    """Paths of the strings ``"inf"``, ``"-inf"``, ``"nan"`` in ``value``, walked as :func:`to_jsonable` walks it.

    Saved with the metadata, they keep such strings strings when :func:`restore_nonfinite` reads it back.
    """
    if isinstance(value, np.ndarray) and value.dtype.kind == "U":
        value = value.tolist()
    if isinstance(value, str):
        return [list(path)] if value in _NONFINITE_TEXT else []
    if isinstance(value, Mapping):
        return [p for k, v in value.items() for p in _literal_strings(v, (*path, str(k)))]
    if isinstance(value, (list, tuple)):
        return [p for i, v in enumerate(value) for p in _literal_strings(v, (*path, i))]
    return []


def _parquet_available() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _digest(doc: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of the metadata (everything but the digest itself)."""
    body = {k: v for k, v in doc.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _columns(name: str, arr: np.ndarray, labels: Labels) -> tuple[list[str], list[str], int]:
    """Index names, component names and the number of index axes of ``arr`` under ``labels``."""
    k = len(labels.index)
    sizes = tuple(v.shape[0] for _, v in labels.index)
    if arr.shape[:k] != sizes:
        raise ParameterError(f"array {name!r} of shape {arr.shape} does not match its index sizes {sizes}")
    ncomp = math.prod(arr.shape[k:])
    generic = [name] if ncomp == 1 else [f"{name}_{i + 1}" for i in range(ncomp)]
    comps = list(labels.columns) if labels.columns else generic
    if len(comps) != ncomp:
        raise ParameterError(f"array {name!r} has {ncomp} components per row, {len(comps)} column names were given")
    return [n for n, _ in labels.index], comps, k


def _index_grid(labels: Labels) -> list[np.ndarray]:
    """Return the index columns of the table, row-major over the leading axes."""
    values = [np.asarray(v) for _, v in labels.index]
    if not values:
        return []
    mesh = np.meshgrid(*values, indexing="ij")
    return [m.reshape(-1) for m in mesh]


def _text(values: np.ndarray) -> list[str]:
    """Column values as exact text: ``repr`` of floats and complex numbers (round trip), ``str`` of the rest."""
    if values.dtype.kind == "f":
        return [repr(float(v)) for v in values]
    if values.dtype.kind == "c":
        return [repr(complex(v)) for v in values]
    return [str(v) for v in values.tolist()]


def _write_table(file: Path, name: str, arr: np.ndarray, labels: Labels, fmt: str) -> list[str]:
    index_names, comps, k = _columns(name, arr, labels)
    grid = _index_grid(labels)
    rows = math.prod(arr.shape[:k])
    flat = arr.reshape(rows, len(comps))
    header = index_names + comps
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        data = {n: g for n, g in zip(index_names, grid)}
        data.update({c: flat[:, j] for j, c in enumerate(comps)})
        pq.write_table(pa.table(data), file)
    else:
        cols = [_text(g) for g in grid] + [_text(flat[:, j]) for j in range(flat.shape[1])]
        with open(file, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            writer.writerows(zip(*cols) if cols else [])
    return header


def save_arrays(
    path: str | os.PathLike[str],
    arrays: Mapping[str, tuple[np.ndarray, Labels] | np.ndarray],
    *,
    kind: str,
    meta: Mapping[str, Any],
    seed: int | None = None,
    fmt: str = "csv",
    overwrite: bool = False,
) -> Path:
    """Write ``arrays`` as labelled tables and ``meta`` to directory ``path``, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output directory (a symbolic link is followed: see the module docstring).
    arrays : mapping of str to (numpy.ndarray, Labels) or numpy.ndarray
        Arrays (any rank; bool, integer, float up to 64 bits, complex up to 128 bits, or str) with how they
        become tables; a bare array is one row per leading index with generic column names.
    kind : str
        Result kind, used by :func:`dmpc.load` to rebuild the object.
    meta : mapping
        Every parameter of the run; stored in ``meta.json``.
    seed : int, optional
        Random seed of the run.
    fmt : {"csv", "parquet"}
        Table format; ``"parquet"`` needs the ``parquet`` extra.
    overwrite : bool
        Replace an existing result at ``path`` (refused by default).  Only a saved result (a directory
        holding ``meta.json``) or an empty directory is ever replaced.

    Returns
    -------
    Path
        The directory written (the resolved one when ``path`` is a symbolic link).

    Raises
    ------
    SaveConflictError
        Another save into the same directory is in progress; or ``path`` already holds a result or other
        files and ``overwrite`` is false; or it holds files that are not a result; or it is not a directory.
    ResultFileError
        The directory cannot be written (permissions, a full disk, a symbolic link loop...); nothing at
        ``path`` was changed.
    ParameterError
        Bad ``fmt``, array names or array dtypes (``ParameterTypeError`` for a ``path`` that is not a path).
    """
    choice("fmt", fmt, ("csv", "parquet"), pair=True)
    if fmt == "parquet" and not _parquet_available():
        raise ParameterError("fmt='parquet' needs pyarrow: pip install 'dmpc[parquet]'")
    if not isinstance(kind, str) or not isinstance(meta, Mapping):
        raise ParameterTypeError(f"kind must be a str and meta a mapping, got {type(kind).__name__} and "
                                 f"{type(meta).__name__}")  # fmt: skip
    if not isinstance(overwrite, (bool, np.bool_)):
        raise ParameterTypeError(f"overwrite must be True or False, got {overwrite!r}")
    entries = _checked_arrays(arrays, fmt)
    given = _path_argument("path", path)
    out = _target(given)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with _save_lock(out):
            _check_target(out, given, bool(overwrite))
            _remove_stale(out)
            tmp = out.parent / f".{out.name}.saving-{uuid.uuid4().hex[:8]}"
            tmp.mkdir()
            try:
                _write_result(tmp, entries, kind=kind, meta=meta, seed=seed, fmt=fmt)
                _install(tmp, out, given)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
    except ResultFileError:
        raise
    except OSError as exc:
        raise ResultFileError(f"cannot save the result to {_shown(given, out)}: {_reason(exc)}; nothing there was "
                              "changed") from exc  # fmt: skip
    return out


def _checked_arrays(arrays: Mapping[str, Any], fmt: str) -> list[tuple[str, np.ndarray, Labels]]:
    """Validate the arrays' names and dtypes before anything is written."""
    if not isinstance(arrays, Mapping):
        raise ParameterTypeError(f"arrays must map names to arrays, got {type(arrays).__name__}")
    out = []
    for name, entry in arrays.items():
        if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith(".") \
                or "\x00" in name:  # fmt: skip
            raise ParameterError(f"array name {name!r} cannot be a file name")
        arr, labels = entry if isinstance(entry, tuple) else (entry, Labels())
        arr = np.asarray(arr)
        kind_ok = arr.dtype.kind in "biuU" or (arr.dtype.kind == "f" and arr.dtype.itemsize <= 8) or (
            arr.dtype.kind == "c" and arr.dtype.itemsize <= 16)  # fmt: skip
        if not kind_ok:
            raise ParameterError(f"array {name!r} has dtype {arr.dtype}, which a table cannot hold exactly "
                                 "(bool, integers, float64, complex128 and str can)")  # fmt: skip
        text = [*labels.columns, *(arr.ravel().tolist() if arr.dtype.kind == "U" else ())]
        try:
            "".join(text).encode("utf-8")
        except UnicodeEncodeError as exc:
            raise ParameterError(f"array {name!r} holds text that is not valid Unicode ({exc.reason})") from None
        if fmt == "parquet" and arr.dtype.kind == "c":
            raise ParameterError(f"array {name!r} is complex, which Parquet cannot hold: save it with fmt='csv'")
        if not labels.index and arr.ndim >= 1:
            labels = Labels((("row", np.arange(arr.shape[0])),), labels.columns)
        _columns(name, arr, labels)
        out.append((name, arr, labels))
    return out


def _path_argument(name: str, path: object) -> Path:
    """``path`` as a :class:`Path`, or a :class:`ParameterTypeError` naming what it is."""
    if isinstance(path, (str, os.PathLike)):
        raw = os.fsdecode(os.fspath(path))
        if raw and "\x00" not in raw:
            return Path(raw)
        raise ParameterError(f"{name} must be a non-empty directory path without NUL characters, got {path!r}")
    raise ParameterTypeError(f"{name} must be a directory path (str or os.PathLike), got {type(path).__name__} "
                             f"{path!r}")  # fmt: skip


def _reason(exc: OSError) -> str:
    """Say what an operating-system error was, and on which file."""
    return f"{exc.strerror or exc}{f' ({exc.filename})' if exc.filename else ''}"


def _shown(given: Path, out: Path) -> str:
    """Name the target as the user gave it, and where a symbolic link led."""
    return str(given) if Path(os.path.abspath(given)) == out else f"{given} (a symbolic link to {out})"


def _target(given: Path) -> Path:
    """Return the directory a save writes: ``given`` with every symbolic link followed (the last one too).

    The rule: a symbolic link is followed as ``open()`` follows it, so a save through a link to a directory
    writes that directory (the link stays a link), and a save through a dangling link creates the directory
    it points to.  A link loop cannot be followed and is refused.
    """
    try:
        os.path.realpath(given, strict=True)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ResultFileError(f"cannot save to {given}: a symbolic link loop is on its way ({exc.filename})") \
                from None  # fmt: skip
    out = Path(os.path.realpath(given))
    if out.parent == out:
        raise ResultFileError(f"cannot save to {given}: it is the root of the filesystem")
    return out


def _check_target(out: Path, given: Path, overwrite: bool) -> None:
    """Refuse a target that is not an empty directory, or a saved result with ``overwrite``."""
    if not os.path.lexists(out):
        return
    where = _shown(given, out)
    if not out.is_dir():
        raise SaveConflictError(f"{where} exists and is not a result directory")
    if not any(out.iterdir()):
        return
    if not overwrite:
        raise SaveConflictError(f"{where} already holds files; pass overwrite=True to replace them, or choose "
                                "another path")  # fmt: skip
    if not (out / "meta.json").is_file():
        raise SaveConflictError(f"{where} holds files that are not a saved result (no meta.json): refusing to "
                                "replace them even with overwrite=True; choose another path")  # fmt: skip


def _remove_stale(out: Path) -> None:
    """Remove what an interrupted save into ``out`` left beside it (its lock is held: nobody writes them)."""
    for tmp in out.parent.glob(f".{glob.escape(out.name)}.saving-*"):
        shutil.rmtree(tmp, ignore_errors=True)
    if out.is_dir():  # an old copy is only removed once the result that replaced it is in place
        for old in out.parent.glob(f".{glob.escape(out.name)}.old-*"):
            shutil.rmtree(old, ignore_errors=True)


@contextmanager
def _save_lock(out: Path) -> Iterator[None]:
    """Hold the save lock of ``out`` (an exclusive ``flock`` of ``.NAME.lock`` beside it) or refuse at once.

    The kernel releases the lock when its holder dies, so a killed save never blocks the next one.  The
    lock file is removed by its holder before it lets go; a process that locked a file already removed
    (a stale inode) notices it and tries again.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: the non-replacing rename still keeps overwrite=False exact
        yield
        return
    lock = out.parent / f".{out.name}.lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise SaveConflictError(f"another save into {out} is in progress (it holds {lock}); this save was "
                                    "refused and wrote nothing") from None  # fmt: skip
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        with suppress(OSError):
            os.unlink(lock)
        os.close(fd)


def _write_result(tmp: Path, entries: list[tuple[str, np.ndarray, Labels]], *, kind: str, meta: Mapping[str, Any],
                  seed: int | None, fmt: str) -> None:  # fmt: skip
    """Write the tables and ``meta.json`` into ``tmp``, flushed to the disk."""
    index: dict[str, Any] = {}
    for name, arr, labels in entries:
        file = tmp / f"{name}.{fmt}"
        header = _write_table(file, name, arr, labels, fmt)
        index[name] = {"file": file.name, "shape": list(arr.shape), "dtype": str(arr.dtype), "columns": header,
                       "index": {n: to_jsonable(v) for n, v in labels.index}, "sha256": _sha256(file)}  # fmt: skip
    doc = {"format": FORMAT, "kind": kind, "meta": to_jsonable(meta), "versions": versions(),
           "seed": to_jsonable(seed), "arrays": index}  # fmt: skip
    literal = _literal_strings(meta)
    if literal:
        doc["meta_strings"] = literal  # strings "nan", "inf", "-inf" of the metadata: not floats on load
    doc["sha256"] = _digest(doc)
    (tmp / "meta.json").write_text(json.dumps(doc, indent=2), encoding="utf-8")
    for file in tmp.iterdir():
        _fsync(file)
    _fsync(tmp)


def _fsync(path: Path) -> None:
    """Flush a file or a directory to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _install(tmp: Path, out: Path, given: Path) -> None:
    """Put the written directory ``tmp`` in place at ``out`` in one atomic step.

    A new target: a rename that cannot replace (``renameat2(RENAME_NOREPLACE)``; where the system lacks it,
    a plain rename, which POSIX refuses onto a non-empty directory).  An existing one (a result, or an
    empty directory): an atomic exchange of the two directories (``renameat2(RENAME_EXCHANGE)``), then
    the old one is removed; where the system lacks it, two renames with the old copy kept until the
    new one is in place.
    """
    try:
        if not os.path.lexists(out):
            if not _renameat2(tmp, out, _RENAME_NOREPLACE):
                os.rename(tmp, out)
        elif _renameat2(tmp, out, _RENAME_EXCHANGE):
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(out, old)
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise SaveConflictError(f"{_shown(given, out)} was created by someone else while this save was "
                                    "written; this save was refused and wrote nothing") from exc  # fmt: skip
        raise
    _fsync(out.parent)


_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2
_AT_FDCWD = -100


@functools.lru_cache(maxsize=1)
def _libc_renameat2() -> Any:
    """``renameat2`` of the C library (Linux, glibc >= 2.28), or ``None``."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """Rename with ``renameat2`` flags; ``False`` when the system or the filesystem does not support them."""
    fn = _libc_renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(dst))


def _read_table(file: Path, data: bytes, fmt: str) -> tuple[list[str], list[np.ndarray]]:
    """Parse the bytes ``data`` of table ``file`` into its header and columns."""
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pq.read_table(pa.BufferReader(data))
        return list(table.column_names), [np.asarray(table.column(c).to_numpy(zero_copy_only=False)) for c in
                                          table.column_names]  # fmt: skip
    rows = list(csv.reader(io.StringIO(data.decode("utf-8"), newline="")))
    if not rows:
        raise ResultFileError(f"{file} is empty")
    header, body = rows[0], rows[1:]
    if any(len(r) != len(header) for r in body):
        raise ResultFileError(f"{file} has rows of different lengths (truncated or edited)")
    cols = [np.array([r[j] for r in body], dtype=object) for j in range(len(header))]
    return header, cols


def _convert(values: np.ndarray, dtype: np.dtype, file: Path, column: str) -> np.ndarray:
    try:
        if dtype.kind == "b":
            if values.dtype.kind == "b":
                return values.astype(bool)
            text = values.astype(str)
            if not np.isin(text, ["True", "False"]).all():
                raise ValueError("not True/False")
            return text == "True"
        if values.dtype.kind == "O" and dtype.kind in "iu":  # exact integers of any size, refused when out of range
            return np.array([int(v) for v in values], dtype=object).astype(dtype)
        if values.dtype.kind == "O" and dtype.kind == "c":
            return np.array([complex(v) for v in values], dtype=dtype)
        return values.astype(dtype) if values.dtype.kind != "O" or dtype.kind != "U" else values.astype(str)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ResultFileError(f"{file}: column {column!r} does not hold {dtype} values ({exc})") from None


#: dtypes a saved table may declare (what :func:`save_arrays` writes).
_LOADABLE = "biufcU"


def load_arrays(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a directory written by :func:`save_arrays`, checking it.

    Returns
    -------
    arrays : dict of str to numpy.ndarray
        The arrays, with their original shapes and dtypes.
    doc : dict
        The parsed ``meta.json`` (keys ``kind``, ``meta``, ``versions``, ``seed``); non-finite floats
        in ``meta`` are restored.

    Raises
    ------
    ResultFileError
        Missing directory or file, unknown format, a checksum, column, index, shape or
        dtype that does not match, a file name outside the directory, a file that cannot be read.
    ParameterTypeError
        ``path`` is not a path (a number, ``None``...).
    """
    root = _path_argument("path", path)
    deadline = time.monotonic() + _LOAD_RETRY_S
    while True:
        before = _identity(root)
        try:
            arrays, doc = _load(root)
            break
        except ResultFileError:
            # a save that replaced the directory while it was read (an atomic exchange) makes the files of two
            # results meet: read the new one again; a directory that did not change is really damaged
            if before is None or _identity(root) == before or time.monotonic() > deadline:
                raise
    paths = doc.get("meta_strings", [])
    keep = frozenset(tuple(p) for p in paths if isinstance(p, list) and all(isinstance(e, (str, int)) for e in p)) \
        if isinstance(paths, list) else frozenset()  # fmt: skip
    doc["meta"] = restore_nonfinite(doc.get("meta", {}), keep)
    return arrays, doc


#: Seconds a load keeps reading again a result that other saves keep replacing while it reads.
_LOAD_RETRY_S = 5.0


def _identity(root: Path) -> tuple[int, int, int] | None:
    """Return the directory's (device, inode, change time), or ``None`` when it is not there."""
    try:
        st = os.stat(root)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_ctime_ns


def _load(root: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One read of the result at ``root`` (see :func:`load_arrays`)."""
    meta_file = root / "meta.json"
    try:
        if not meta_file.is_file():
            raise ResultFileError(f"no saved result at {root} (no meta.json)")
        doc = _read_meta(meta_file)
        arrays = {name: _load_array(root, meta_file, name, info) for name, info in _described(doc, meta_file)}
    except ResultFileError:
        raise
    except OSError as exc:
        raise ResultFileError(f"cannot read the result at {root}: {_reason(exc)}") from exc
    return arrays, doc


def _read_meta(meta_file: Path) -> dict[str, Any]:
    """Parse ``meta.json`` and check its format and its digest."""
    try:
        doc = json.loads(meta_file.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ResultFileError(f"{meta_file} is not readable JSON: {exc}") from None
    found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ResultFileError(f"{meta_file} is not a dmpc result of format {FORMAT} (found {found!r}); "
                              "results saved by older versions must be re-run")  # fmt: skip
    if doc.get("sha256") != _digest(doc):
        raise ResultFileError(f"{meta_file} was altered after saving (its SHA-256 does not match)")
    if not isinstance(doc.get("meta", {}), dict):
        raise ResultFileError(f"{meta_file}: 'meta' is not a mapping")
    return doc


def _described(doc: Mapping[str, Any], meta_file: Path) -> list[tuple[str, Mapping[str, Any]]]:
    """Return ``(name, description)`` of every array, checked to have the keys :func:`save_arrays` writes."""
    arrays = doc.get("arrays")
    if not isinstance(arrays, dict):
        raise ResultFileError(f"{meta_file}: 'arrays' is not a mapping of array descriptions")
    keys = {"file": str, "shape": list, "dtype": str, "columns": list, "index": dict, "sha256": str}
    for name, info in arrays.items():
        bad = [k for k, t in keys.items() if not isinstance(info, dict) or not isinstance(info.get(k), t)]
        if bad:
            raise ResultFileError(f"{meta_file}: the description of array {name!r} has no valid {', '.join(bad)}")
    return list(arrays.items())


def _load_array(root: Path, meta_file: Path, name: str, info: Mapping[str, Any]) -> np.ndarray:
    """Read, check and convert one table."""
    fname = info["file"]
    if Path(fname).name != fname or fname.startswith(".") or "\x00" in fname:
        raise ResultFileError(f"{meta_file}: file {fname!r} of array {name!r} is outside the result directory")
    file = root / fname
    if not file.is_file():
        raise ResultFileError(f"{file} is missing (array {name!r})")
    data = file.read_bytes()  # read once: the bytes checked are the bytes parsed (another save may replace the file)
    if hashlib.sha256(data).hexdigest() != info["sha256"]:
        raise ResultFileError(f"{file} was altered after saving (its SHA-256 does not match)")
    try:
        shape = tuple(int(s) for s in info["shape"])
        dtype = np.dtype(info["dtype"])
        if dtype.kind not in _LOADABLE or any(s < 0 for s in shape):
            raise ValueError(f"dtype {dtype} or shape {shape} is not one a save writes")
        index = {str(n): np.asarray(restore_nonfinite(v)) for n, v in info["index"].items()}
        fmt = "parquet" if file.suffix == ".parquet" else "csv"
        header, cols = _read_table(file, data, fmt)
        if header != info["columns"]:
            raise ResultFileError(f"{file}: columns {header} differ from {info['columns']}")
        k = len(index)
        rows = math.prod(shape[:k]) if k <= len(shape) else -1
        ncomp = len(header) - k
        if rows < 0 or ncomp < 0 or any(c.shape[0] != rows for c in cols) or ncomp * rows != math.prod(shape) \
                or any(v.ndim != 1 or v.shape[0] != s for v, s in zip(index.values(), shape)):  # fmt: skip
            raise ResultFileError(f"{file}: {cols[0].shape[0] if cols else 0} rows x {ncomp} columns do not make "
                                  f"shape {shape}")  # fmt: skip
        grid = _index_grid(Labels(tuple(index.items())))
        for (n, expected), got, g_expected in zip(index.items(), cols[:k], grid):
            g = _convert(got, np.asarray(expected).dtype, file, n)
            if not np.array_equal(g, g_expected):
                raise ResultFileError(f"{file}: index column {n!r} is not in the saved order (rows reordered or lost)")
        values = np.column_stack([_convert(c, dtype, file, h) for c, h in zip(cols[k:], header[k:])]) \
            if ncomp else np.zeros((rows, 0), dtype=dtype)  # fmt: skip
        return values.astype(dtype).reshape(shape)
    except ResultFileError:
        raise
    except OSError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError, IndexError, MemoryError) as exc:
        # a description that save_arrays did not write (its digest was recomputed), or a table that does not parse
        raise ResultFileError(f"{file}: cannot be read as array {name!r} ({type(exc).__name__}: {exc})") from exc


def require_positive(doc: Mapping[str, Any], key: str, file: Path) -> float:
    """Read ``doc["meta"][key]`` as a positive finite float, or raise :class:`ResultFileError`."""
    try:
        value = float(doc["meta"][key])
    except (KeyError, TypeError, ValueError):
        raise ResultFileError(f"{file}: meta has no numeric {key!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise ResultFileError(f"{file}: {key} = {value:g} is not a positive period")
    return value
