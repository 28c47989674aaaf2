"""One settings object: TeamOptions and FleetOptions, the deprecated keywords, and the fleet file's keys.

The references are independent of the code under test: the old keyword spelling (which ran through its
own validation before this object existed) against the new one, the documented parameter targets, and
Python's own dataclass and signature machinery.
"""

import dataclasses
import inspect
import warnings

import numpy as np
import pytest

import dmpc
from dmpc import graphs, models, studies
from dmpc.errors import DimensionError, ParameterError, ParameterTypeError
from dmpc.options import TeamOptions
from dmpc.scheduler import build_team

X0 = [[50.0], [-35.0], [60.0], [-200.0]]


def topo():
    return graphs.periodic(graphs.thesis_ch3_switching())


def si(bounds=True):
    return dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2, u_bounds=(-20, 20) if bounds else None)


def _params(fn) -> int:
    return len(inspect.signature(fn).parameters)


# ----------------------------------------------------------------------------- the targets of issue 19
def test_the_entry_points_take_few_parameters():
    from dmpc.runtime import run_fleet

    counts = {"simulate": _params(dmpc.simulate), "run_fleet": _params(run_fleet), "build_team": _params(build_team)}
    assert counts["simulate"] <= 14, counts
    assert counts["run_fleet"] <= 10, counts
    assert counts["build_team"] <= 6, counts


def test_every_option_is_spelled_once():
    """No entry point types a team option out again: each is a field of TeamOptions only."""
    from dmpc.engine import run_arrays
    from dmpc.runtime import run_fleet
    from dmpc.runtime.options import FleetOptions

    team = {f.name for f in dataclasses.fields(TeamOptions)}
    fleet = {f.name for f in dataclasses.fields(FleetOptions)}
    assert not team & fleet
    for fn in (dmpc.simulate, build_team, run_fleet, run_arrays, studies.simulate_batch):
        spelled = set(inspect.signature(fn).parameters)
        assert not spelled & team, (fn.__name__, spelled & team)
        assert not spelled & fleet, (fn.__name__, spelled & fleet)


# ----------------------------------------------------------------------------- the object
def test_options_are_frozen_and_replace_checks_again():
    opts = TeamOptions(solver="daqp")
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.solver = "osqp"
    assert opts.replace(max_age=3).max_age == 3 and opts.max_age is None
    with pytest.raises(ParameterError, match="max_age"):
        opts.replace(max_age=-1)
    with pytest.raises(ParameterTypeError, match=r"did you mean 'max_age'"):
        opts.replace(max_ag=3)
    assert dataclasses.replace(opts, weighted=True).weighted is True


@pytest.mark.parametrize(
    ("name", "closest"),
    [("solvr", "solver"), ("pinnig", "pinning"), ("leader_previw", "leader_preview"), ("offset", "offsets"),
     ("on_non_finite", "on_nonfinite"), ("max_ages", "max_age"), ("solver_setting", "solver_settings")],
)  # fmt: skip
def test_a_misspelled_option_names_the_closest(name, closest):
    with pytest.raises(ParameterTypeError, match=rf"no option '{name}' \(did you mean '{closest}'\?\)"):
        TeamOptions(**{name: 1})
    with pytest.raises(TypeError, match=rf"did you mean '{closest}'"):  # also a TypeError, as Python's own
        dmpc.simulate(si(), topo(), X0, 5, **{name: 1})
    with pytest.raises(ParameterTypeError, match=rf"did you mean '{closest}'"):
        dmpc.simulate(si(), topo(), X0, 5, {name: 1})


def test_a_misspelled_value_names_the_closest():
    with pytest.raises(ParameterError, match=r"on_nonfinite must be one of .*got 'exclud' \(did you mean 'exclude'"):
        TeamOptions(on_nonfinite="exclud")
    with pytest.raises(ParameterError, match=r"exchange must be one of .*\(did you mean 'plan'"):
        TeamOptions(exchange="plans")
    with pytest.raises(ParameterTypeError, match="exchange must be one of"):
        TeamOptions(exchange=3)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"weighted": "yes"}, ParameterTypeError, "weighted must be True or False"),
        ({"leader_preview": 1}, ParameterTypeError, "leader_preview must be True or False"),
        ({"solver": 3}, ParameterTypeError, "solver must be a backend name"),
        ({"solver": ""}, ParameterTypeError, "solver must be a backend name"),
        ({"solver_settings": {1: 2}}, ParameterTypeError, "solver_settings must be a mapping of setting names"),
        ({"max_age": 1.5}, ParameterTypeError, "max_age must be an integer"),
        ({"max_age": True}, ParameterTypeError, "max_age must be an integer"),
        ({"disturbance": 3}, ParameterError, r"disturbance must be a callable \(t, x\)"),
        ({"plant": object()}, ParameterError, r"plant must have a step\(t, dt, x, u\) method"),
        ({"dropout": [1, 2]}, ParameterError, "dropout must map agents"),
        ({"collision_graph": "everyone"}, ParameterError, "collision_graph must be 'all', 'communication'"),
        ({"tol": 0.0}, ParameterError, "tol must be > 0"),
        ({"tol": float("nan")}, ParameterError, "tol must be > 0"),
        ({"fallback_warning": 1.5}, ParameterError, r"fallback_warning is a share in \(0, 1\]"),
        ({"leader": "up"}, ParameterTypeError, "leader must be a value"),
    ],
)
def test_a_bad_value_is_refused_when_the_object_is_made(kwargs, error, match):
    with pytest.raises(error, match=match):
        TeamOptions(**kwargs)


def test_options_compare_by_value_arrays_included():
    a = TeamOptions(leader=np.array([1.0]), pinning=np.array([1.0, 0.0, 0.0, 0.0]), solver_settings={"eps_abs": 1e-6})
    assert a == TeamOptions(leader=np.array([1.0]), pinning=np.array([1.0, 0.0, 0.0, 0.0]),
                            solver_settings={"eps_abs": 1e-6})  # fmt: skip
    assert a != a.replace(leader=np.array([2.0])) and a != a.replace(solver_settings=None)
    assert TeamOptions() == TeamOptions(fallback_warning=0.1) and TeamOptions() != "TeamOptions()"


def test_options_survive_pickling():
    """Studies ship options to worker processes."""
    import pickle

    from dmpc.runtime.options import FleetOptions

    opts = TeamOptions(leader=np.array([1.0]), pinning=[1, 0, 0, 0], solver="daqp", dropout={1: (2, 5)})
    back = pickle.loads(pickle.dumps(opts))
    assert back == opts and back.dropout == {1: (2, 5)}
    fleet = FleetOptions(mode="async", period=0.05)
    assert pickle.loads(pickle.dumps(fleet)) == fleet


def test_options_are_given_by_name():
    with pytest.raises(ParameterTypeError, match="takes its options by name"):
        TeamOptions("daqp")
    with pytest.raises(ParameterTypeError, match="options must be a TeamOptions, a mapping"):
        dmpc.simulate(si(), topo(), X0, 5, "daqp")


def test_shapes_that_need_the_team_are_checked_when_it_is_built():
    opts = TeamOptions(u0=[[0.0, 1.0]] * 4)  # a valid object: the team's m is not known yet
    with pytest.raises(DimensionError, match=r"u0 must have shape \(4, 1\)"):
        dmpc.simulate(si(), topo(), X0, 5, opts)
    with pytest.raises(ParameterError, match=r"dropout agent must be in 0\.\.3"):
        dmpc.simulate(si(), topo(), X0, 5, TeamOptions(dropout={7: 2}))


# ----------------------------------------------------------------------------- the old keywords
SCENARIOS = {
    "daqp": {"solver": "daqp"},
    "leader": {"leader": np.array([10.0]), "pinning": [1, 0, 0, 0], "solver": "daqp", "tol": 0.5},
    "osqp, plan exchange, max_age": {"solver": "osqp", "exchange": "plan", "max_age": 2},
    "kernel, offsets": {"offsets": [[0.0], [1.0], [2.0], [3.0]], "weighted": True},
    "dropout, u0, exclude": {"dropout": {1: (3, 8)}, "u0": [[1.0]] * 4, "on_nonfinite": "exclude"},
    "estimate_disturbance": {"estimate_disturbance": True, "fallback_warning": 0.5},
}


def _same(a, b):
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.status, b.status)
    assert a.meta["engine"] == b.meta["engine"] and a.meta["solver"] == b.meta["solver"]
    assert a.meta["tol"] == b.meta["tol"] and a.meta["exchange"] == b.meta["exchange"]
    assert sorted(a.extras) == sorted(b.extras)


@pytest.mark.parametrize("engine", [None, "agents"])
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_the_old_keywords_warn_and_give_the_same_run(name, engine):
    kw = SCENARIOS[name]
    with pytest.warns(DeprecationWarning, match=r"simulate\(.*\) is deprecated: pass options=dmpc.TeamOptions\("):
        old = dmpc.simulate(si(), topo(), X0, 20, engine=engine, progress=False, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        new = dmpc.simulate(si(), topo(), X0, 20, TeamOptions(**kw), engine=engine, progress=False)
        mapped = dmpc.simulate(si(), topo(), X0, 20, kw, engine=engine, progress=False)
    _same(old, new)
    _same(new, mapped)


def test_the_warning_names_every_old_keyword_and_the_callers_line():
    with pytest.warns(DeprecationWarning) as caught:
        dmpc.simulate(si(), topo(), X0, 3, solver="daqp", max_age=2, progress=False)
    (w,) = [c for c in caught if c.category is DeprecationWarning]
    assert "options=dmpc.TeamOptions(solver=..., max_age=...)" in str(w.message)
    assert w.filename == __file__  # points at the call, not into dmpc


def test_an_option_given_both_ways_is_refused():
    with pytest.raises(ParameterTypeError, match=r"got \['solver'\] both as keywords and in options="):
        dmpc.simulate(si(), topo(), X0, 3, TeamOptions(solver="daqp"), solver="osqp")


def test_old_keywords_add_to_the_options_given():
    with pytest.warns(DeprecationWarning, match=r"simulate\(max_age=\.\.\.\)"):
        old = dmpc.simulate(si(), topo(), X0, 10, TeamOptions(solver="daqp"), max_age=1, progress=False)
    new = dmpc.simulate(si(), topo(), X0, 10, TeamOptions(solver="daqp", max_age=1), progress=False)
    _same(old, new)


def test_build_team_and_the_batch_take_the_options_too():
    with pytest.warns(DeprecationWarning, match=r"build_team\(solver=\.\.\., max_age=\.\.\.\) is deprecated"):
        old = build_team(si(), topo(), X0, solver="daqp", max_age=2)
    new = build_team(si(), topo(), X0, TeamOptions(solver="daqp", max_age=2))
    assert old.options == new.options and old.max_age == new.max_age == 2
    x0s = np.array([X0, [[1.0], [2.0], [3.0], [4.0]]])
    with pytest.warns(DeprecationWarning, match=r"simulate_batch\(solver=\.\.\.\)"):
        old_runs = studies.simulate_batch(si(), topo(), x0s, 10, solver="daqp", progress=False)
    new_runs = studies.simulate_batch(si(), topo(), x0s, 10, options=TeamOptions(solver="daqp"), progress=False)
    for a, b in zip(old_runs, new_runs):
        _same(a, b)
    with pytest.raises(ParameterError, match=r"unknown options \['solvr'\] \(did you mean 'solver'"):
        studies.simulate_batch(si(), topo(), x0s, 10, solvr="daqp")


# ----------------------------------------------------------------------------- the runtime
def test_fleet_options_check_and_hint():
    from dmpc.runtime.options import FleetOptions

    assert FleetOptions().mode == "sync"
    with pytest.raises(ParameterTypeError, match=r"no option 'timout' \(did you mean 'timeout'"):
        FleetOptions(timout=1.0)
    with pytest.raises(ParameterError, match=r"mode must be one of .*\(did you mean 'async'"):
        FleetOptions(mode="asnyc")
    for bad in (0.0, -1.0, float("inf"), float("nan"), 4000.0):
        with pytest.raises(ParameterError, match="timeout"):
            FleetOptions(timeout=bad)
    with pytest.raises(ParameterTypeError, match="timeout"):
        FleetOptions(timeout="2")


def test_run_fleet_maps_old_keywords_and_refuses_before_starting(tmp_path):
    """Old keywords warn (both kinds) and reach the checks; what a fleet cannot honour is refused first."""
    from dmpc.runtime import run_fleet

    with pytest.warns(DeprecationWarning) as caught, pytest.raises(ParameterError, match="needs a positive period"):
        run_fleet(si(), topo(), X0, 5, max_age=2, mode="async", workdir=tmp_path)
    said = " ".join(str(c.message) for c in caught if c.category is DeprecationWarning)
    assert (
        "options=dmpc.TeamOptions(max_age=...)" in said
        and "fleet=dmpc.runtime.FleetOptions(mode=..., workdir=...)" in said
    )
    for refused in ({"plant": si().plant()}, {"disturbance": lambda t, x: np.zeros((4, 1))}):
        with pytest.raises(ParameterError, match=f"cannot honour {next(iter(refused))}="):
            run_fleet(si(), topo(), X0, 5, refused)  # in options=
        with pytest.raises(ParameterError, match=f"cannot honour {next(iter(refused))}="):
            run_fleet(si(), topo(), X0, 5, **refused)  # as the old keyword: refused before any warning
    with pytest.raises(ParameterError, match="cannot honour channel="):
        run_fleet(si(), topo(), X0, 5, channel=dmpc.Channel(0.1))
    with pytest.raises(ParameterError, match=r"cannot honour strategy= / solver='batched'"):
        run_fleet(si(), topo(), X0, 5, {"solver": "batched"})
    with pytest.raises(ParameterTypeError, match=r"no option 'mod' \(did you mean 'mode'"):
        run_fleet(si(), topo(), X0, 5, mod="async")
    with pytest.raises(ParameterError, match="mode='async' needs a positive period"):
        run_fleet(si(), topo(), X0, 5, fleet={"mode": "async"})
    assert not list(tmp_path.iterdir())  # nothing started


def test_the_fleet_file_takes_its_keys_from_the_options():
    """A key of the fleet file that is an option has the option's check and default."""
    from dmpc.runtime.fleetfile import SCHEMA
    from dmpc.runtime.options import FleetOptions

    top = SCHEMA[""]
    for cls, names in ((TeamOptions, ("exchange", "weighted", "leader_preview", "solver", "solver_settings",
                                      "estimate_disturbance", "max_age")),
                       (FleetOptions, ("timeout", "start_timeout", "finish_timeout"))):  # fmt: skip
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        for name in names:
            assert top[name].default == defaults[name], name
            with pytest.raises(ParameterError, match=f"f.toml: {name}"):
                top[name].check(f"f.toml: {name}", {"a": [1]} if name != "solver_settings" else 5)
    assert SCHEMA["security"]["auth"].default == FleetOptions().auth
