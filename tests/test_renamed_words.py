"""One meaning per word (docs/architecture.md): the renamed names, and the old ones kept for one release.

Each old spelling issues a :class:`DeprecationWarning` that names the new one and gives what the new one
gives; the new spellings work without a warning.
"""

from __future__ import annotations

import importlib
import shutil
import sys
import warnings

import numpy as np
import pytest

import dmpc
import dmpc.studies
from dmpc import graphs, models
from dmpc.controllers.mpc import CondensedMPC
from solvers.bench.sets import QUICK_SETS, load, load_dir

TEAM_FILE = QUICK_SETS / "team-N100-Hp10-Hu5.npz"


def _fresh_import(name: str):
    """Import ``name`` anew (its module-level deprecation warning fires on import only)."""
    sys.modules.pop(name, None)
    return importlib.import_module(name)


def _no_deprecation(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        return fn(*args, **kwargs)


def _write_old_kind(src, dst, kind="fleet"):
    """Write the team recording ``src`` as ``dmpc bench`` of the earlier release wrote it: kind, family and name
    ``"fleet"``, and the digest of its specification with that kind."""
    import json

    from dmpc.bench import sets as dsets

    with np.load(src, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    meta = json.loads(str(arrays["meta"]))
    spec = {**dsets.TeamSpec(100, 10, 5, 3).spec(), "kind": kind}
    meta.update({**spec, "spec_digest": dsets._digest(spec)})
    arrays.update(
        kind=np.array(kind),
        family=np.array(kind),
        name=np.array(f"{kind}-N100-Hp10-Hu5"),
        meta=np.array(json.dumps(meta, sort_keys=True)),
        spec_digest=np.array(meta["spec_digest"]),
    )
    with open(dst, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return dst


# ----------------------------------------------------------------------------- "fleet" -> "team" in the QP bench
def test_old_bench_module_paths_import_with_a_warning_and_are_the_team_ones():
    from dmpc.bench import team
    from solvers.bench import team as solvers_team

    with pytest.warns(DeprecationWarning, match=r"dmpc\.bench\.team"):
        old = _fresh_import("dmpc.bench.fleet")
    assert old.record_fleet is team.record_team and old.fleet_controller is team.team_controller
    assert old.NeighbourTopology is team.NeighbourTopology and old.random_neighbours is team.random_neighbours
    with pytest.warns(DeprecationWarning, match=r"solvers\.bench\.team"):
        sold = _fresh_import("solvers.bench.fleet")
    assert sold.fleet_benchmark is solvers_team.team_benchmark
    assert sold.peak_memory_batched is solvers_team.peak_memory_batched


def test_record_fleet_gives_the_recording_record_team_gives():
    from dmpc.bench.team import record_team

    with pytest.warns(DeprecationWarning):
        old = _fresh_import("dmpc.bench.fleet")
    a, b = old.record_fleet(6, 2, seed=3, warmup=1), _no_deprecation(record_team, 6, 2, seed=3, warmup=1)
    assert a.kind == b.kind == "team" and a.name == b.name == "team-N6-Hp10-Hu5"
    for key in ("P", "C", "q", "l", "u", "x", "u_prev", "step", "agent"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def test_old_names_of_the_recording_specs_warn():
    from dmpc.bench import sets

    for old, new in (("FleetSpec", "TeamSpec"), ("FLEETS", "TEAMS"), ("QUICK_FLEETS", "QUICK_TEAMS")):
        with pytest.warns(DeprecationWarning, match=rf"dmpc\.bench\.sets\.{new}"):
            assert getattr(sets, old) is getattr(sets, new)
    assert [s.kind for s in sets.QUICK_TEAMS] == ["team", "table"]
    with pytest.raises(AttributeError, match="no attribute 'FLEET'"):
        sets.FLEET  # noqa: B018


def test_a_recording_of_the_old_kind_loads_as_team(tmp_path):
    path = _write_old_kind(TEAM_FILE, tmp_path / "fleet-N100-Hp10-Hu5.npz")
    with np.load(path) as d:
        assert str(d["kind"]) == "fleet"  # the file really is in the old form
    with pytest.warns(DeprecationWarning, match=r"kind 'fleet' is deprecated, read as 'team'"):
        old = load(path)
    new = _no_deprecation(load, TEAM_FILE)
    assert (old.kind, old.family, old.name) == ("team", "team", "fleet-N100-Hp10-Hu5")
    for key in ("P", "C", "q", "l", "u", "x", "u_prev", "reference", "step", "agent", "status"):
        np.testing.assert_array_equal(getattr(old, key), getattr(new, key))
    with pytest.warns(DeprecationWarning):
        assert [r.name for r in load_dir(tmp_path, kinds=["fleet"])] == ["fleet-N100-Hp10-Hu5"]
    with pytest.warns(DeprecationWarning):
        assert [r.kind for r in load_dir(tmp_path, kinds=["team"])] == ["team"]
    # saved again, it is written in the new form (and loads without a warning)
    again = _no_deprecation(load, old.save(tmp_path / "resaved.npz"))
    assert again.kind == "team"
    with np.load(tmp_path / "resaved.npz") as d:
        assert str(d["kind"]) == "team"


def test_the_harness_runs_the_team_benchmark_on_an_old_recording(tmp_path):
    from solvers.bench.__main__ import run

    sets = tmp_path / "sets"
    sets.mkdir()
    shutil.copy(QUICK_SETS / "si-active-Hp5-Hu2.npz", sets)
    _write_old_kind(TEAM_FILE, sets / "fleet-N100-Hp10-Hu5.npz")
    with pytest.warns(DeprecationWarning, match="read as 'team'"):
        path = run(True, tmp_path / "out", sets, solver_list="daqp", log=lambda _: None)
    text = path.read_text()
    assert "## Team benchmark" in text and "Fleet benchmark" not in text
    rows = (tmp_path / "out" / "team.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("100,")
    assert float(rows[1].split(",")[rows[0].split(",").index("max_diff_batched_vs_daqp")]) < 1e-8
    # run(fleet=False) is the deprecated spelling of run(team=False): no team benchmark
    with pytest.warns(DeprecationWarning, match=r"use run\(team=\.\.\.\)"), warnings.catch_warnings():
        warnings.filterwarnings("ignore", "recording 'fleet", DeprecationWarning)
        run(True, tmp_path / "off", sets, solver_list="daqp", fleet=False, log=lambda _: None)
    assert not (tmp_path / "off" / "team.csv").exists()


def test_no_fleet_still_skips_the_team_benchmark_with_a_warning(capsys):
    from solvers.bench.__main__ import parser

    assert _no_deprecation(parser().parse_args, []).no_team is False
    assert _no_deprecation(parser().parse_args, ["--no-team"]).no_team is True
    with pytest.warns(DeprecationWarning, match="--no-fleet is deprecated: use --no-team"):
        assert parser().parse_args(["--no-fleet"]).no_team is True
    assert "use --no-team" in capsys.readouterr().err
    assert "--no-team" in parser().format_help() and "--no-fleet" not in parser().format_help()
    from dmpc.bench.__main__ import parser as dmpc_parser

    with pytest.warns(DeprecationWarning, match="use --no-team"):
        assert dmpc_parser().parse_args(["--quick", "--no-fleet"]).no_team is True


# ----------------------------------------------------------------------------- "recorder"
def _si_team():
    mpc = CondensedMPC(models.single_integrator(0.1), 5, 2, u_bounds=(-20, 20), du_bounds=(-5, 5))
    return mpc, graphs.periodic(graphs.thesis_ch3_switching()), [[50.0], [-35.0], [60.0], [-200.0]]


def test_qp_capture_old_names_warn_and_capture_the_same_qps():
    from dmpc.bench import QPCapture

    with pytest.warns(DeprecationWarning, match=r"dmpc\.bench\.capture"):
        old_module = _fresh_import("dmpc.bench.recorder")
    assert old_module.QPRecorder is QPCapture
    import dmpc.bench

    with pytest.warns(DeprecationWarning, match=r"use dmpc\.bench\.QPCapture"):
        from dmpc.bench import QPRecorder
    assert QPRecorder is QPCapture
    mpc, topo, x0 = _si_team()
    old, new = QPRecorder(stride=2), _no_deprecation(QPCapture, stride=2)
    dmpc.simulate(mpc, topo, x0, 6, {"solver": "daqp"}, hooks=[old, new], progress=False)
    a, b = old.recording("a"), new.recording("b")
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.u, b.u)
    with pytest.raises(AttributeError):
        dmpc.bench.QPRecordr  # noqa: B018


def test_the_loops_step_log_keeps_its_old_name():
    from dmpc.loop import Scheduler
    from dmpc.record import StepLog

    with pytest.warns(DeprecationWarning, match=r"use dmpc\.record\.StepLog"):
        from dmpc.record import Recorder
    assert Recorder is StepLog
    with pytest.warns(DeprecationWarning, match=r"use dmpc\.record\.StepLog"):
        from dmpc.scheduler import Recorder as again
    assert again is StepLog
    import dmpc.scheduler

    assert "StepLog" in dmpc.scheduler.__all__ and "Recorder" not in dmpc.scheduler.__all__
    from dmpc.team import build_team
    from dmpc.transports import InProcessBus

    mpc, topo, x0 = _si_team()
    sched = Scheduler(build_team(mpc, topo, x0), InProcessBus(None, N=4))
    assert isinstance(sched.record, StepLog)


# ----------------------------------------------------------------------------- plan() / plant()
def test_plan_is_the_deprecated_spelling_of_plan_from():
    model = models.double_integrator(0.1, 1)
    mpc = CondensedMPC(model, 6, 3, u_bounds=(-1.0, 1.0))
    x, u_prev = np.array([1.0, -0.5]), np.array([0.2])
    dU = np.array([[0.1], [-0.3], [0.05]])
    new = _no_deprecation(mpc.plan_from, x, u_prev, dU)
    with pytest.warns(DeprecationWarning, match=r"use CondensedMPC\.plan_from\(\)"):
        old = mpc.plan(x, u_prev, dU)
    # an independent rollout of the model: u = u_prev + cumsum(dU), held after Hu
    u = u_prev + np.cumsum(dU, axis=0)
    u = np.vstack([u, np.repeat(u[-1:], 3, axis=0)])
    xs, xk = [], x
    for uk in u:
        xk = model.A @ xk + model.B @ uk
        xs.append(xk)
    for plan in (old, new):
        np.testing.assert_allclose(plan.states, np.array(xs), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(plan.inputs, u, rtol=0, atol=1e-15)
    assert callable(mpc.plant)  # the other method keeps its name


# ----------------------------------------------------------------------------- "batched": strategy=, not solver=
def _shared_di():
    mpc = CondensedMPC(models.double_integrator(0.1, 2, output="state"), 8, 4, u_bounds=(-1.0, 1.0),
                       du_bounds=(-0.2, 0.2))  # fmt: skip
    rng = np.random.default_rng(4)
    x0 = np.zeros((6, 4))
    x0[:, :2] = rng.uniform(-2.0, 10.0, (6, 2))
    return mpc, graphs.ring(6), x0


def _meta(res):
    m = res.meta
    return m["engine"], m["solver"], m["solver_settings"], m["strategy"]["type"]


@pytest.mark.parametrize("engine", [None, "agents", "arrays"])
def test_solver_batched_is_the_deprecated_spelling_of_strategy_batched(engine):
    mpc, topo, x0 = _shared_di()
    settings = {"solver_settings": {"max_rounds": 4}}
    with pytest.warns(DeprecationWarning, match=r"solver='batched' is deprecated: pass strategy='batched'") as caught:
        old = dmpc.simulate(mpc, topo, x0, 30, {"solver": "batched", **settings}, engine=engine, progress=False)
    assert [w.filename for w in caught if "solver='batched'" in str(w.message)] == [__file__]
    new = _no_deprecation(dmpc.simulate, mpc, topo, x0, 30, settings, strategy="batched", engine=engine,
                          progress=False)  # fmt: skip
    np.testing.assert_array_equal(old.x, new.x)
    np.testing.assert_array_equal(old.u, new.u)
    assert _meta(old) == _meta(new)
    assert _meta(new)[0] == ("agents" if engine == "agents" else "arrays")  # the automatic choice: the array engine
    assert _meta(new)[1:3] == ("batched", {"max_rounds": 4})
    # an independent reference: DAQP, one exact solve per agent, on the per-agent loop
    daqp = _no_deprecation(dmpc.simulate, mpc, topo, x0, 30, {"solver": "daqp"}, engine="agents", progress=False)
    np.testing.assert_allclose(new.x, daqp.x, rtol=0, atol=1e-8)


def test_the_old_spelling_in_a_batch_and_as_a_keyword_warns_at_the_callers_line():
    mpc, topo, x0 = _shared_di()
    with pytest.warns(DeprecationWarning) as caught:
        old = dmpc.studies.simulate_batch(mpc, topo, np.stack([x0, x0[::-1]]), 10, solver="batched", progress=False)
    mine = [w for w in caught if "pass strategy='batched'" in str(w.message)]
    assert len(mine) == 2 and {w.filename for w in mine} == {__file__}  # once per run
    new = _no_deprecation(dmpc.studies.simulate_batch, mpc, topo, np.stack([x0, x0[::-1]]), 10,
                          strategy="batched", progress=False)  # fmt: skip
    for a, b in zip(old, new):
        np.testing.assert_array_equal(a.x, b.x)
        assert _meta(a) == _meta(b)
    with pytest.raises(dmpc.errors.ParameterError, match="do not pass strategy= as well"):
        dmpc.simulate(mpc, topo, x0, 2, {"solver": "batched"}, strategy="batched")


def test_strategy_batched_runs_on_the_array_engine_with_the_per_agent_loops_numbers():
    """The one engine change: strategy="batched" (the string) is now chosen for the array engine, as
    solver="batched" always was; the per-agent loop's Batched strategy gives the same numbers within 1e-9."""
    mpc, topo, x0 = _shared_di()
    auto = _no_deprecation(dmpc.simulate, mpc, topo, x0, 60, strategy="batched", progress=False)
    loop = _no_deprecation(dmpc.simulate, mpc, topo, x0, 60, strategy="batched", engine="agents", progress=False)
    assert auto.meta["engine"] == "arrays" and loop.meta["engine"] == "agents"
    assert loop.meta["strategy"]["type"] == "Batched"
    np.testing.assert_allclose(auto.x, loop.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(auto.u, loop.u, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(auto.status, loop.status)
    # beside a named solver, strategy="batched" stays the per-agent loop's Batched strategy, as before
    named = _no_deprecation(dmpc.simulate, mpc, topo, x0, 5, {"solver": "daqp"}, strategy="batched", progress=False)
    assert named.meta["engine"] == "agents" and named.meta["strategy"]["type"] == "Batched"
    # a Batched object is a strategy the loop runs: the per-agent loop
    obj = _no_deprecation(dmpc.simulate, mpc, topo, x0, 5, strategy=dmpc.strategies.Batched(), progress=False)
    assert obj.meta["engine"] == "agents"


def test_run_fleet_refuses_both_spellings():
    pytest.importorskip("zenoh")
    from dmpc.runtime import run_fleet

    mpc, topo, x0 = _shared_di()
    with pytest.raises(dmpc.errors.ParameterError, match=r"solver='batched' \(the deprecated spelling of strategy="):
        run_fleet(mpc, topo, x0, 3, {"solver": "batched"})
    with pytest.raises(dmpc.errors.ParameterError, match="strategy="):
        run_fleet(mpc, topo, x0, 3, strategy="batched")


def _team_jobs_only(monkeypatch):
    from dmpc.bench import sets as dsets

    every = dsets.jobs
    monkeypatch.setattr(dsets, "jobs", lambda quick=False: [j for j in every(quick) if j.name.startswith("team-")])
    return dsets


def test_record_all_moves_an_up_to_date_recording_of_the_old_name(tmp_path, monkeypatch):
    """A sets directory of an earlier release holds fleet-N...: it becomes team-N..., so nothing is read twice."""
    dsets = _team_jobs_only(monkeypatch)
    old = _write_old_kind(TEAM_FILE, tmp_path / "fleet-N100-Hp10-Hu5.npz")
    with np.load(old) as d:  # written by the earlier release: its digests are the old job's
        stored_code = str(d["code_digest"])
    monkeypatch.setattr(dsets, "code_digest", lambda: stored_code)
    lines = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        (path,) = dsets.record_all(tmp_path, quick=True, log=lines.append)
    assert path.name == "team-N100-Hp10-Hu5.npz" and not old.exists()
    assert lines == ["[record] fleet-N100-Hp10-Hu5.npz: the former name of team-N100-Hp10-Hu5, renamed to "
                     "team-N100-Hp10-Hu5.npz", "[record] team-N100-Hp10-Hu5: up to date"]  # fmt: skip
    moved, shipped = _no_deprecation(load, path), load(TEAM_FILE)
    assert (moved.kind, moved.name) == ("team", "team-N100-Hp10-Hu5")
    assert moved.meta["spec_digest"] == shipped.meta["spec_digest"]
    for key in ("q", "l", "u", "x", "reference"):
        np.testing.assert_array_equal(getattr(moved, key), getattr(shipped, key))
    assert [r.name for r in _no_deprecation(load_dir, tmp_path)] == ["team-N100-Hp10-Hu5"]


def test_record_all_removes_a_stale_recording_of_the_old_name(tmp_path, monkeypatch):
    dsets = _team_jobs_only(monkeypatch)
    shutil.copy(TEAM_FILE, tmp_path / "team-N100-Hp10-Hu5.npz")
    old = _write_old_kind(TEAM_FILE, tmp_path / "fleet-N100-Hp10-Hu5.npz")
    with np.load(TEAM_FILE) as d:
        stored_code = str(d["code_digest"])
    monkeypatch.setattr(dsets, "code_digest", lambda: stored_code)
    lines = []
    dsets.record_all(tmp_path, quick=True, log=lines.append)
    assert not old.exists() and "removed (stale or superseded)" in lines[0] and lines[1].endswith("up to date")
    assert [r.name for r in _no_deprecation(load_dir, tmp_path)] == ["team-N100-Hp10-Hu5"]
