"""Saves and loads under attack: concurrent saves, symbolic links, full disks, torn and tampered files.

The rules under test (``dmpc.io``):

- concurrent saves into one directory: exactly one wins, every other gets a ``SaveConflictError``;
- a symbolic link is followed (as ``open()`` follows it): the directory it points to is written, the link
  stays a link; a dangling link creates the directory it names; a loop is refused; nothing is left beside;
- ``overwrite=True`` replaces a saved result (or an empty directory), never other files;
- ``dmpc.load`` returns the exact original or raises ``ResultFileError`` naming the file, whatever was done
  to the files (property tests over random saves and random damage).
"""

from __future__ import annotations

import errno
import json
import multiprocessing
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import dmpc
from dmpc import graphs, io, models
from dmpc.errors import DMPCError, ParameterTypeError, ResultFileError, SaveConflictError

FAST = settings(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def runs():
    """Three short runs that differ (their seeds and first states), to tell whose save is on disk."""
    mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=3, Hu=2)
    return [dmpc.simulate(mpc, graphs.chain(3), [[float(k)], [2.0], [3.0]], 6, seed=k, label=f"run{k}")
            for k in range(6)]  # fmt: skip


def _same_result(a, b) -> bool:
    arrays_a, arrays_b = a.arrays(), b.arrays()
    return arrays_a.keys() == arrays_b.keys() and all(
        _same_array(arrays_a[k][0], arrays_b[k][0]) for k in arrays_a
    ) and a.meta.get("seed") == b.meta.get("seed")  # fmt: skip


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal dtype, shape and values: NaN where the other has NaN, every other value bit for bit (-0.0 kept)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind in "fc":
        nan_a, nan_b = np.isnan(a), np.isnan(b)
        if not np.array_equal(nan_a, nan_b):
            return False
        return a[~nan_a].tobytes() == b[~nan_b].tobytes()
    return bool(np.array_equal(a, b))


def _leftovers(parent: Path, *keep: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name not in keep)


# ----------------------------------------------------------------------------- concurrent saves
def _save_at_barrier(run, target: str, overwrite: bool, barrier, queue, k: int) -> None:
    barrier.wait()
    try:
        run.save(target, overwrite=overwrite)
        queue.put((k, "ok", ""))
    except SaveConflictError as exc:
        queue.put((k, "conflict", str(exc)))
    except BaseException as exc:  # reported to the test, which fails on it
        queue.put((k, "raw", f"{type(exc).__name__}: {exc}"))


def _race(runs, target: Path, overwrite: bool) -> list[tuple[int, str, str]]:
    ctx = multiprocessing.get_context("fork")
    barrier, queue = ctx.Barrier(len(runs)), ctx.Queue()
    procs = [ctx.Process(target=_save_at_barrier, args=(r, str(target), overwrite, barrier, queue, k))
             for k, r in enumerate(runs)]  # fmt: skip
    for p in procs:
        p.start()
    outcomes = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    return sorted(outcomes)


def test_six_concurrent_saves_of_a_new_directory_one_wins_the_others_are_refused(runs, tmp_path):
    outcomes = _race(runs, tmp_path / "r", overwrite=False)
    kinds = [kind for _, kind, _ in outcomes]
    assert "raw" not in kinds, outcomes
    assert kinds.count("ok") == 1, outcomes
    winner = next(k for k, kind, _ in outcomes if kind == "ok")
    assert _same_result(dmpc.load(tmp_path / "r"), runs[winner])
    for _, kind, message in outcomes:
        if kind == "conflict":
            assert "in progress" in message or "already holds files" in message
    assert _leftovers(tmp_path, "r") == []


def test_concurrent_overwrites_leave_exactly_one_complete_result(runs, tmp_path):
    runs[0].save(tmp_path / "r")
    outcomes = _race(runs, tmp_path / "r", overwrite=True)
    assert all(kind in ("ok", "conflict") for _, kind, _ in outcomes), outcomes
    winners = [k for k, kind, _ in outcomes if kind == "ok"]
    assert winners  # at least the first to take the lock
    back = dmpc.load(tmp_path / "r")
    assert any(_same_result(back, runs[k]) for k in winners)
    assert _leftovers(tmp_path, "r") == []


def _killed_mid_save(run, target: str) -> None:
    calls = {"n": 0}
    real = io._write_table

    def die(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*args, **kwargs)

    io._write_table = die
    run.save(target, overwrite=True)


def test_a_save_killed_midway_leaves_the_old_result_and_does_not_block_the_next(runs, tmp_path):
    runs[0].save(tmp_path / "r")
    proc = multiprocessing.get_context("fork").Process(target=_killed_mid_save, args=(runs[1], str(tmp_path / "r")))
    proc.start()
    proc.join(timeout=60)
    assert proc.exitcode == -signal.SIGKILL
    assert _same_result(dmpc.load(tmp_path / "r"), runs[0])  # untouched
    runs[2].save(tmp_path / "r", overwrite=True)  # the kernel released the dead save's lock
    assert _same_result(dmpc.load(tmp_path / "r"), runs[2])
    assert _leftovers(tmp_path, "r") == []  # its half-written directory was cleared


def test_a_save_while_another_holds_the_lock_is_refused_at_once(runs, tmp_path, monkeypatch):
    inner = {}
    real = io._check_target

    def save_inside(out, given, overwrite):
        if not inner:
            inner["done"] = True
            with pytest.raises(SaveConflictError, match=r"another save into .* is in progress"):
                runs[1].save(tmp_path / "r", overwrite=True)
        return real(out, given, overwrite)

    monkeypatch.setattr(io, "_check_target", save_inside)
    runs[0].save(tmp_path / "r")
    assert inner and _same_result(dmpc.load(tmp_path / "r"), runs[0])
    assert _leftovers(tmp_path, "r") == []


# ----------------------------------------------------------------------------- symbolic links and odd targets
def test_a_link_to_a_result_is_followed_and_stays_a_link(runs, tmp_path):
    runs[0].save(tmp_path / "T")
    (tmp_path / "L").symlink_to("T")
    assert runs[1].save(tmp_path / "L", overwrite=True) == tmp_path / "T"
    assert (tmp_path / "L").is_symlink() and os.readlink(tmp_path / "L") == "T"
    assert _same_result(dmpc.load(tmp_path / "L"), runs[1]) and _same_result(dmpc.load(tmp_path / "T"), runs[1])
    with pytest.raises(SaveConflictError, match=r"L \(a symbolic link to .*T\) already holds files"):
        runs[2].save(tmp_path / "L")
    assert _leftovers(tmp_path, "T", "L") == []


def test_a_dangling_link_creates_the_directory_it_names(runs, tmp_path):
    (tmp_path / "L").symlink_to(tmp_path / "later" / "T")
    runs[0].save(tmp_path / "L")
    assert (tmp_path / "L").is_symlink() and _same_result(dmpc.load(tmp_path / "later" / "T"), runs[0])
    assert _leftovers(tmp_path, "L", "later") == [] and _leftovers(tmp_path / "later", "T") == []


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_link_to_a_file_and_a_file_are_refused_and_kept(runs, tmp_path, overwrite):
    (tmp_path / "f").write_text("precious")
    (tmp_path / "L").symlink_to("f")
    for target in ("L", "f"):
        with pytest.raises(SaveConflictError, match="exists and is not a result directory"):
            runs[0].save(tmp_path / target, overwrite=overwrite)
    assert (tmp_path / "f").read_text() == "precious" and (tmp_path / "L").is_symlink()
    assert _leftovers(tmp_path, "f", "L") == []


def test_link_loops_are_refused(runs, tmp_path):
    (tmp_path / "A").symlink_to("B")
    (tmp_path / "B").symlink_to("A")
    for target in ("A", "A/inner"):
        with pytest.raises(ResultFileError, match="symbolic link loop"):
            runs[0].save(tmp_path / target)
    assert _leftovers(tmp_path, "A", "B") == []


def test_overwrite_never_replaces_files_that_are_not_a_result(runs, tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "notes.txt").write_text("precious")
    with pytest.raises(SaveConflictError, match=r"not a saved result .* even with overwrite=True"):
        runs[0].save(tmp_path / "home", overwrite=True)
    assert (tmp_path / "home" / "notes.txt").read_text() == "precious"
    (tmp_path / "empty").mkdir()
    runs[0].save(tmp_path / "empty")  # an empty directory is filled
    assert _same_result(dmpc.load(tmp_path / "empty"), runs[0])
    assert _leftovers(tmp_path, "home", "empty") == []


def test_overwrite_false_on_an_existing_result_changes_nothing(runs, tmp_path):
    runs[0].save(tmp_path / "r")
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
    with pytest.raises(SaveConflictError, match="already holds files; pass overwrite=True"):
        runs[1].save(tmp_path / "r")
    assert {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()} == before


def test_without_renameat2_the_saves_keep_their_rules(runs, tmp_path, monkeypatch):
    """On systems without an atomic exchange the plain renames keep overwrite=False exact and leave nothing."""
    monkeypatch.setattr(io, "_renameat2", lambda src, dst, flags: False)
    runs[0].save(tmp_path / "r")
    runs[1].save(tmp_path / "r", overwrite=True)
    assert _same_result(dmpc.load(tmp_path / "r"), runs[1])
    assert _leftovers(tmp_path, "r") == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_parent_is_a_named_error(runs, tmp_path):
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    try:
        with pytest.raises(ResultFileError, match=r"cannot save the result to .*ro/r: Permission denied"):
            runs[0].save(tmp_path / "ro" / "r")
    finally:
        (tmp_path / "ro").chmod(0o755)


def test_a_parent_that_refuses_writes_is_a_named_error(runs, tmp_path, monkeypatch):
    """The same as above for any user: every write into the directory is refused as the kernel would."""
    parent = tmp_path / "ro"
    parent.mkdir()
    real_open, real_mkdir = os.open, os.mkdir

    def refuse(path, *args, **kwargs):
        if Path(path).parent == parent:
            raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(os, "open", lambda path, flags, *a, **k: refuse(path) or real_open(path, flags, *a, **k))
    monkeypatch.setattr(os, "mkdir", lambda path, *a, **k: refuse(path) or real_mkdir(path, *a, **k))
    with pytest.raises(ResultFileError, match=r"cannot save the result to .*ro/r: Permission denied"):
        runs[0].save(parent / "r")
    monkeypatch.undo()
    assert _leftovers(parent) == []


@pytest.mark.parametrize("failing", ["_write_table", "_fsync"])
def test_a_full_disk_is_a_named_error_and_the_old_result_stays(runs, tmp_path, monkeypatch, failing):
    runs[0].save(tmp_path / "r")
    calls = {"n": 0}
    real = getattr(io, failing)

    def full(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(*args, **kwargs)

    monkeypatch.setattr(io, failing, full)
    with pytest.raises(ResultFileError, match="No space left on device; nothing there was changed"):
        runs[1].save(tmp_path / "r", overwrite=True)
    monkeypatch.undo()
    assert _same_result(dmpc.load(tmp_path / "r"), runs[0])
    assert _leftovers(tmp_path, "r") == []


@pytest.mark.parametrize("path", [42, None, 3.5, ["r"], object()])
def test_wrong_path_types_are_type_errors(runs, path):
    for call in (lambda: dmpc.load(path), lambda: runs[0].save(path)):
        with pytest.raises(ParameterTypeError, match="path must be a directory path") as err:
            call()
        assert isinstance(err.value, TypeError) and isinstance(err.value, DMPCError)


def test_empty_and_root_paths_are_refused(runs):
    with pytest.raises(dmpc.ParameterError, match="non-empty directory path"):
        runs[0].save("")
    with pytest.raises(ResultFileError, match="root of the filesystem"):
        runs[0].save("/", overwrite=True)


# ----------------------------------------------------------------------------- round trips and damage (properties)
_NAMES = st.text("abcdefghij_", min_size=1, max_size=6)
_TEXT = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=6)
_DTYPES = {
    "float64": st.floats(width=64),
    "float32": st.floats(width=32),
    "int64": st.integers(-(2**63), 2**63 - 1),
    "uint64": st.integers(0, 2**64 - 1),
    "int8": st.integers(-128, 127),
    "bool": st.booleans(),
    "complex128": st.complex_numbers(allow_nan=True, allow_infinity=True),
    "U6": _TEXT,
}


@st.composite
def _arrays(draw):
    out = {}
    for name in draw(st.lists(_NAMES, min_size=1, max_size=4, unique=True)):
        dtype = draw(st.sampled_from(sorted(_DTYPES)))
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3))
        out[name] = draw(hnp.arrays(np.dtype(dtype), shape, elements=_DTYPES[dtype]))
    return out


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats() | _TEXT
    | st.sampled_from(["nan", "inf", "-inf"]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_TEXT, inner, max_size=3),
    max_leaves=8,
)  # fmt: skip


def _same_json(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (np.isnan(a) and np.isnan(b)) or (a == b and np.copysign(1, a) == np.copysign(1, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_json(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_json(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


@settings(FAST, max_examples=60)
@given(arrays=_arrays(), meta=st.dictionaries(_TEXT, _JSON, max_size=4), fmt=st.sampled_from(["csv", "parquet"]))
def test_every_saved_array_and_metadata_comes_back_exactly(tmp_path_factory, arrays, meta, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
        arrays = {k: v for k, v in arrays.items() if v.dtype.kind != "c"}  # Parquet has no complex numbers
    path = io.save_arrays(tmp_path_factory.mktemp("r") / "r", arrays, kind="probe", meta=meta, fmt=fmt)
    back, doc = io.load_arrays(path)
    assert back.keys() == arrays.keys()
    for name, arr in arrays.items():
        assert _same_array(back[name], arr), (name, arr, back[name])
    assert _same_json(doc["meta"], _restored(meta)), (doc["meta"], meta)


def _restored(meta):
    """What the metadata is after the round trip: JSON types (tuples as lists), floats kept, strings kept."""
    if isinstance(meta, dict):
        return {str(k): _restored(v) for k, v in meta.items()}
    if isinstance(meta, (list, tuple)):
        return [_restored(v) for v in meta]
    return meta


_DAMAGE = st.sampled_from(["truncate", "flip", "delete", "append", "garbage", "swap-lines", "empty"])


@settings(FAST, max_examples=120)
@given(arrays=_arrays(), damage=_DAMAGE, which=st.integers(0, 50), where=st.floats(0, 1), bit=st.integers(0, 7))
def test_a_damaged_save_loads_exactly_or_is_refused_naming_a_file(tmp_path_factory, arrays, damage, which, where,
                                                                   bit):  # fmt: skip
    path = io.save_arrays(tmp_path_factory.mktemp("r") / "r", arrays, kind="probe", meta={"label": "x"})
    files = sorted(path.iterdir())
    file = files[which % len(files)]
    data = file.read_bytes()
    at = int(where * max(len(data) - 1, 0))
    if damage == "truncate":
        file.write_bytes(data[:at])
    elif damage == "flip" and data:
        file.write_bytes(data[:at] + bytes([data[at] ^ (1 << bit)]) + data[at + 1 :])
    elif damage == "delete":
        file.unlink()
    elif damage == "append":
        file.write_bytes(data + b"\n1,2,3\n")
    elif damage == "garbage":
        file.write_bytes(bytes((at * 7 + k * 13 + bit) % 256 for k in range(64)))
    elif damage == "swap-lines":
        lines = data.split(b"\n")
        if len(lines) > 2:
            lines[1], lines[-2] = lines[-2], lines[1]
        file.write_bytes(b"\n".join(lines))
    elif damage == "empty":
        file.write_bytes(b"")
    try:
        back, doc = io.load_arrays(path)
    except ResultFileError as exc:
        assert str(path) in str(exc)  # the message names the result (and the file when one is at fault)
        return
    assert back.keys() == arrays.keys() and doc["meta"] == {"label": "x"}
    for name, arr in arrays.items():
        assert _same_array(back[name], arr)


def _rehashed(path: Path, change) -> None:
    doc = json.loads((path / "meta.json").read_text())
    change(doc)
    doc["sha256"] = io._digest(doc)
    (path / "meta.json").write_text(json.dumps(doc))


_EDITS = {
    "arrays-not-a-dict": lambda d: d.update(arrays=[1, 2]),
    "array-description-a-number": lambda d: d["arrays"].update(t=5),
    "no-file-key": lambda d: d["arrays"]["t"].pop("file"),
    "shape-of-strings": lambda d: d["arrays"]["t"].update(shape=["a"]),
    "negative-shape": lambda d: d["arrays"]["y"].update(shape=[-7, 3, 1]),
    "object-dtype": lambda d: d["arrays"]["y"].update(dtype="object"),
    "nonsense-dtype": lambda d: d["arrays"]["y"].update(dtype="no such dtype"),
    "index-not-a-dict": lambda d: d["arrays"]["y"].update(index=3),
    "index-of-dicts": lambda d: d["arrays"]["y"].update(index={"t": [{"a": 1}]}),
    "meta-a-list": lambda d: d.update(meta=[1]),
    "no-kind": lambda d: d.pop("kind"),
    "kind-a-number": lambda d: d.update(kind=3),
    "no-T": lambda d: d["meta"].pop("T"),
    "y-two-dimensional": lambda d: d["arrays"]["y"].update(shape=[7, 3]),
    "per-agent-table-badly-named": lambda d: d["arrays"].update({"x.one": d["arrays"]["t"]}),
    "no-status": lambda d: d["arrays"].pop("status"),
}


@pytest.mark.parametrize("edit", sorted(_EDITS))
def test_a_consistently_rehashed_but_edited_save_is_refused(runs, tmp_path, edit):
    """An editor who recomputes the digest still gets a named error, never a raw one or a wrong result."""
    path = runs[0].save(tmp_path / "r")
    _rehashed(path, _EDITS[edit])
    with pytest.raises(ResultFileError, match=str(tmp_path)):
        dmpc.load(path)


@pytest.mark.parametrize("content", [b"\xff\xfe{}", b"[1, 2]", b"3", b'"format"', b"{" * 5000 + b"}" * 5000])
def test_a_meta_json_that_is_not_ours_is_refused_naming_it(runs, tmp_path, content):
    path = runs[0].save(tmp_path / "r")
    (path / "meta.json").write_bytes(content)
    with pytest.raises(ResultFileError, match=r"meta\.json"):
        dmpc.load(path)


def test_a_table_that_is_a_directory_or_unreadable_is_a_named_error(runs, tmp_path):
    path = runs[0].save(tmp_path / "r")
    (path / "y.csv").unlink()
    (path / "y.csv").mkdir()
    with pytest.raises(ResultFileError, match=r"y\.csv is missing"):
        dmpc.load(path)


def test_strings_that_spell_nonfinite_floats_stay_strings(runs, tmp_path):
    res = runs[0]
    res.meta["label"] = "nan"
    try:
        back = dmpc.load(res.save(tmp_path / "r"))
    finally:
        res.meta["label"] = "run0"
    assert back.meta["label"] == "nan" and back.meta["tol"] is None


def test_arrays_a_table_cannot_hold_exactly_are_refused_before_writing(tmp_path):
    for bad in (np.array([1, "a"], dtype=object), np.array([1.0], dtype=np.longdouble), np.array([b"x"])):
        with pytest.raises(dmpc.ParameterError, match="cannot hold exactly"):
            io.save_arrays(tmp_path / "r", {"a": bad}, kind="probe", meta={})
    with pytest.raises(dmpc.ParameterError, match="not valid Unicode"):
        io.save_arrays(tmp_path / "r", {"a": np.array(["\udc80"])}, kind="probe", meta={})
    assert _leftovers(tmp_path) == []


def test_a_load_while_another_process_overwrites_returns_one_whole_result(runs, tmp_path):
    """Reads racing atomic exchanges never mix two results: each load is one of them, exactly."""
    runs[0].save(tmp_path / "r")
    ctx = multiprocessing.get_context("fork")
    stop = ctx.Event()

    def writer():
        k = 0
        while not stop.is_set():
            runs[1 + k % 2].save(tmp_path / "r", overwrite=True)
            k += 1

    proc = ctx.Process(target=writer)
    proc.start()
    try:
        loaded, refused = 0, 0
        for _ in range(150):
            try:
                back = dmpc.load(tmp_path / "r")
            except ResultFileError:
                refused += 1  # only if the directory changed under every read for 5 s (one read alone: ~20%)
                continue
            assert any(_same_result(back, r) for r in runs[:3])
            loaded += 1
    finally:
        stop.set()
        proc.join(timeout=60)
    assert refused <= 2, (loaded, refused)


def test_a_parent_that_is_a_file_is_a_named_error(runs, tmp_path):
    (tmp_path / "f").write_text("precious")
    with pytest.raises(ResultFileError, match=r"cannot save the result to .*f/r: (Not a directory|File exists)"):
        runs[0].save(tmp_path / "f" / "r")
    assert (tmp_path / "f").read_text() == "precious" and _leftovers(tmp_path, "f") == []
