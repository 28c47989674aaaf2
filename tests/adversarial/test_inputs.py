"""Every public input checked at the edge: random wrong types, shapes and values for each option of each public
call give a ``dmpc.errors.DMPCError`` that is also a ``ValueError`` or ``TypeError`` (or a correct result when
the drawn value happens to be valid), never a raw exception and never a hang."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import dmpc
from dmpc import fixedtime as ft
from dmpc import graphs, models, scenarios, studies
from dmpc.errors import DMPCError, ParameterTypeError
from dmpc.options import TEAM_OPTIONS

from .wrong_inputs import WRONG, clean

FAST = settings(derandomize=True, deadline=None, max_examples=120,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])  # fmt: skip
MPC = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=3, Hu=2, u_bounds=(-1, 1))
A3 = graphs.chain(3)
X0 = [[1.0], [2.0], [3.0]]
SIMULATE = {
    "controllers": MPC, "topology": A3, "x0": X0, "steps": 3, "u0": None, "solver": None, "solver_settings": None,
    "leader": None, "pinning": None, "leader_preview": True, "weighted": False, "offsets": None, "channel": None,
    "exchange": None, "collision_graph": None, "disturbance": None, "estimate_disturbance": False, "max_age": None,
    "plant": None, "strategy": None, "hooks": (), "on_nonfinite": "raise", "dropout": None, "fallback_warning": 0.1,
    "progress": False, "seed": None, "label": "", "tol": None, "max_wall_s": None,
}  # fmt: skip


def _simulate(**kwargs):
    """``dmpc.simulate(**kwargs)`` with the team options among ``kwargs`` passed as one ``TeamOptions``."""
    options = {name: kwargs.pop(name) for name in list(kwargs) if name in TEAM_OPTIONS}
    return dmpc.simulate(**kwargs, options=dmpc.TeamOptions(**options))


@settings(FAST, max_examples=400)
@given(option=st.sampled_from(sorted(SIMULATE)), value=WRONG)
def test_simulate_with_one_wrong_option(option, value):
    if option == "steps" and isinstance(value, int) and 20 < value <= 10**9:
        return  # many steps: a long run, not a wrong input
    out = clean(lambda: _simulate(**{**SIMULATE, option: value}))
    if isinstance(out, dmpc.SimulationResult):
        assert out.steps == (value if option == "steps" else 3) and np.isfinite(out.x).all()


@settings(FAST)
@given(option=st.sampled_from(["leader", "pinning", "leader_preview", "offsets"]), value=WRONG)
def test_simulate_leader_follower_with_one_wrong_option(option, value):
    kwargs = {**SIMULATE, "leader": [1.0], "pinning": [1.0, 0.0, 0.0], option: value}
    clean(lambda: _simulate(**kwargs))


@settings(FAST)
@given(value=WRONG, where=st.sampled_from(["disturbance", "leader"]))
def test_callables_that_return_wrong_things(value, where):
    if where == "disturbance":
        clean(
            lambda: dmpc.simulate(MPC, A3, X0, 3, dmpc.TeamOptions(disturbance=lambda t, x: value)),
            allow_nonfinite=True,
        )
    else:
        clean(lambda: dmpc.simulate(MPC, A3, X0, 3,
                                    dmpc.TeamOptions(leader=lambda t: value if t > 0 else [1.0], pinning=[1, 0, 0])),
              allow_nonfinite=True)  # fmt: skip


CONDENSED = {"model": models.double_integrator(0.1), "Hp": 4, "Hu": 2, "Q": None, "R": None, "u_bounds": (-1, 1),
             "du_bounds": None, "x_bounds": None, "form": "incremental", "Qf": None, "S": None, "soft_state": True,
             "soft_penalty": 1e4, "solver_settings": None}  # fmt: skip


@settings(FAST, max_examples=250)
@given(option=st.sampled_from(sorted(CONDENSED)), value=WRONG)
def test_condensed_mpc_with_one_wrong_option(option, value):
    clean(lambda: dmpc.CondensedMPC(**{**CONDENSED, option: value}))


@settings(FAST)
@given(option=st.sampled_from(["x", "u_prev", "ref", "solver"]), value=WRONG)
def test_condensed_mpc_solve_with_one_wrong_input(option, value):
    kwargs = {"x": [1.0, 0.0], "u_prev": [0.0], "ref": [0.0, 0.0], "solver": "osqp", option: value}
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1), Hp=4, Hu=2, u_bounds=(-1, 1))
    out = clean(lambda: mpc.solve(**kwargs))
    if isinstance(out, tuple):
        plan, info = out
        assert not info.success or np.isfinite(plan).all()


_SPEC = dmpc.CondensedMPC(models.double_integrator(0.1), Hp=4, Hu=2, u_bounds=(-1, 1)).describe()


@settings(FAST)
@given(key=st.sampled_from(sorted(_SPEC)), value=WRONG, model_key=st.sampled_from(["A", "B", "T", "C"]))
def test_controller_specs_with_one_wrong_entry(key, value, model_key):
    from dmpc import controllers

    spec = {**_SPEC, key: value}
    clean(lambda: controllers.build(spec))
    clean(lambda: controllers.build({**_SPEC, "model": {**_SPEC["model"], model_key: value}}))


_MODELS = {
    "single_integrator": (models.single_integrator, {"T": 0.1, "dim": 1}),
    "double_integrator": (models.double_integrator, {"T": 0.1, "dim": 1, "output": "position"}),
    "LinearModel": (models.LinearModel, {"A": [[1.0]], "B": [[0.1]], "T": 0.1, "C": None, "state_names": None,
                                         "state_units": None, "input_units": None, "method": "zoh"}),
    "discretize": (models.discretize, {"Ac": [[0.0]], "Bc": [[1.0]], "T": 0.1, "method": "zoh"}),
}  # fmt: skip


@settings(FAST, max_examples=200)
@given(name=st.sampled_from(sorted(_MODELS)), data=st.data(), value=WRONG)
def test_models_with_one_wrong_argument(name, data, value):
    fn, base = _MODELS[name]
    option = data.draw(st.sampled_from(sorted(base)))
    clean(lambda: fn(**{**base, option: value}))


_GRAPHS = {
    "periodic": (graphs.periodic, {"mats": [A3], "dwell": 1}),
    "fixed": (graphs.fixed, {"mat": A3}),
    "schedule": (graphs.schedule, {"mats": [A3], "indices": [0], "after": "hold"}),
    "random_switching": (graphs.random_switching, {"mats": [A3], "seed": 1, "dwell": 1}),
    "laplacian": (graphs.laplacian, {"adjacency": A3}),
    "pinned_laplacian": (graphs.pinned_laplacian, {"adjacency": A3, "pinning": [1, 0, 0]}),
    "lambda_min_max": (graphs.lambda_min_max, {"adjacency": A3, "pinning": [1, 0, 0]}),
    "has_spanning_tree": (graphs.has_spanning_tree, {"adjacency": A3}),
    "in_neighbors": (graphs.in_neighbors, {"adjacency": A3, "i": 1}),
    "reachable_from": (graphs.reachable_from, {"adjacency": A3, "root": 0}),
    "union": (graphs.union, {"adjacencies": [A3]}),
    "directed": (graphs.directed, {"n": 3, "edges": [(0, 1)]}),
    "ring": (graphs.ring, {"n": 4}),
    "as_topology": (graphs.as_topology, {"value": A3}),
    "from_description": (graphs.from_description, {"description": graphs.fixed(A3).describe()}),
    "LeaderFollowerNetwork": (ft.LeaderFollowerNetwork, {"adjacency": graphs.thesis_fig22_followers()[0],
                                                         "pinning": graphs.thesis_fig22_followers()[1]}),
}  # fmt: skip


@settings(FAST, max_examples=250)
@given(name=st.sampled_from(sorted(_GRAPHS)), data=st.data(), value=WRONG)
def test_graphs_with_one_wrong_argument(name, data, value):
    fn, base = _GRAPHS[name]
    option = data.draw(st.sampled_from(sorted(base)))
    clean(lambda: fn(**{**base, option: value}))


@settings(FAST)
@given(mats=st.lists(hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=4),
                                elements=st.floats(-1, 2)), min_size=1, max_size=3))  # fmt: skip
def test_topologies_of_matrices_of_random_shapes(mats):
    out = clean(lambda: dmpc.simulate(MPC, mats, X0, 2))
    assert isinstance(out, (DMPCError, dmpc.SimulationResult))


@settings(FAST)
@given(option=st.sampled_from(["loss", "delay", "seed", "burst_enter", "burst_exit", "burst_loss", "noise"]),
       value=WRONG)  # fmt: skip
def test_channel_with_one_wrong_option(option, value):
    clean(lambda: dmpc.simulate(MPC, A3, X0, 3, channel=dmpc.Channel(**{option: value})))


@settings(FAST)
@given(option=st.sampled_from(["tasks", "workers", "retries", "chunksize", "progress", "desc", "report", "dask"]),
       value=WRONG)  # fmt: skip
def test_studies_run_with_one_wrong_option(option, value):
    if option == "dask" and isinstance(value, str) and "://" in value:
        return  # a (malformed) address: tested with a short connect timeout in test_studies_faults.py
    kwargs = {"tasks": [1, 2], "workers": 1, "progress": False, option: value}
    if option == "workers" and isinstance(value, int) and not isinstance(value, bool) and value > 1:
        kwargs["workers"] = 1  # a pool of processes: valid, and slow to start for nothing
    clean(lambda: studies.run(repr, **kwargs))  # repr takes any task: only the options are wrong


@settings(FAST)
@given(path=st.one_of(st.none(), st.integers(), st.floats(), st.lists(st.text(max_size=2), max_size=2),
                      st.just(object()), st.dictionaries(st.text(max_size=1), st.integers(), max_size=1)))  # fmt: skip
def test_load_and_save_with_a_path_that_is_not_a_path(path):
    res = _RESULT
    for call in (lambda: dmpc.load(path), lambda: res.save(path)):
        err = clean(call)
        assert isinstance(err, ParameterTypeError) and isinstance(err, TypeError)


_RESULT = dmpc.simulate(MPC, A3, X0, 3)
_METHODS = {
    "consensus_time": {"tol": 0.1},
    "settling_time": {"tol": 0.1, "measure": None},
    "spread": {"components": None},
    "summary": {"tol": None},
    "states": {"i": 0},
    "inputs": {"i": 0},
}


@settings(FAST)
@given(method=st.sampled_from(sorted(_METHODS)), data=st.data(), value=WRONG)
def test_result_methods_with_one_wrong_argument(method, data, value):
    base = _METHODS[method]
    option = data.draw(st.sampled_from(sorted(base)))
    clean(lambda: getattr(_RESULT, method)(**{**base, option: value}))


_NET = ft.LeaderFollowerNetwork(*graphs.thesis_fig22_followers())
_SI = {"net": _NET, "alpha": 0.5, "beta": 0.5, "a": 0.3, "eps": 3.14, "u0_max": 0.1, "d_max": 0.2}
_SIM = {"x0": [3.0, 2, 1, -1, -2, -3], "leader_x0": [0.0], "t_final": 0.2, "leader_input": None, "disturbance": None,
        "xhat0": None, "dt": None, "sample_period": None, "scheme": "implicit"}  # fmt: skip


@settings(FAST, max_examples=200)
@given(where=st.sampled_from(["protocol", "simulate"]), data=st.data(), value=WRONG)
def test_fixed_time_protocols_with_one_wrong_input(where, data, value):
    if where == "protocol":
        option = data.draw(st.sampled_from(sorted(_SI)))
        clean(lambda: ft.SingleIntegratorProtocol(**{**_SI, option: value}))
        return
    option = data.draw(st.sampled_from(sorted(_SIM)))
    if option == "t_final" and isinstance(value, (int, float)) and not isinstance(value, bool) and 1 < value < 1e300:
        return  # a long horizon is a long run (refused only beyond the engine's step limit), not a wrong input
    proto = ft.SingleIntegratorProtocol(**_SI)
    clean(lambda: proto.simulate(**{**_SIM, option: value}), allow_nonfinite=True)


_SCENARIO_PARAMS = [(name, p) for name in scenarios.names() for p in scenarios.registry.get(name).params]
#: Values of the wrong type for each kind of scenario parameter (the declaration refuses them before running).
_WRONG_FOR = {
    "int": st.one_of(st.text(max_size=3), st.floats(), st.lists(st.integers(), max_size=2), st.booleans()),
    "float": st.one_of(st.text(max_size=3), st.lists(st.floats(), max_size=2), st.booleans(),
                       st.sampled_from([float("nan"), float("inf"), 10**400])),
    "bool": st.one_of(st.integers(), st.text(max_size=3), st.floats()),
    "str": st.one_of(st.integers(), st.floats(), st.lists(st.text(max_size=2), max_size=2)),
    "choice": st.one_of(st.integers(), st.text(max_size=3).filter(lambda s: s not in ("multiple", "single"))),
    "choices": st.one_of(st.integers(), st.lists(st.integers(), min_size=1, max_size=2),
                         st.just(["no-such-variant"])),
    "ints": st.one_of(st.text(max_size=3), st.floats(), st.lists(st.text(max_size=2), min_size=1, max_size=2),
                      st.just([])),
    "array": st.one_of(st.text(min_size=1, max_size=3), st.sampled_from([float("nan"), [1, float("inf")], 10**400]),
                       st.lists(st.lists(st.integers(), max_size=2), min_size=2, max_size=3).filter(
                           lambda v: len({len(r) for r in v}) > 1)),
}  # fmt: skip


@settings(FAST, max_examples=250)
@given(which=st.sampled_from(_SCENARIO_PARAMS), data=st.data())
def test_scenario_overrides_of_the_wrong_type_are_refused_before_running(which, data):
    name, param = which
    value = data.draw(_WRONG_FOR[param.kind])
    if param.optional and value is None:
        return
    err = clean(lambda: scenarios.run(name, **{param.name: value}))
    assert isinstance(err, DMPCError), f"{name} ran with {param.name}={value!r}"
    assert param.name in str(err)
    text = value if isinstance(value, str) else repr(value)
    cli = clean(lambda: scenarios.registry.get(name).param(param.name).parse(text))
    assert not isinstance(cli, Exception) or isinstance(cli, DMPCError)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: dmpc.CondensedMPC(models.single_integrator(0.1), 3, 2, u_bounds=("a", "b")),
         r"u_bounds\[0\] \(lower\) must be a numeric array"),
        (lambda: dmpc.simulate(MPC, [graphs.chain(4), graphs.chain(3)], X0, 3),
         r"mats\[1\] must have shape \(4, 4\) like mats\[0\]"),
        (lambda: dmpc.simulate(MPC, A3, X0, 9, dmpc.TeamOptions(leader=lambda t: [1.0] if t < 0.3 else [1.0, 2.0],
                                                                pinning=[1, 0, 0])),
         r"leader\(t\) returned shape \(2,\) at t = 0\.\d+ s but \(1,\) at t = 0"),
        (lambda: dmpc.load(42), "path must be a directory path"),
        (lambda: dmpc.simulate(MPC, A3, X0, 3, dmpc.TeamOptions(solver="gurobi")), "unknown solver 'gurobi'"),
        (lambda: dmpc.simulate(MPC, A3, [[1e200], [0.0], [0.0]], 3), r"x0 must be at most 1e\+150 in magnitude"),
        (lambda: dmpc.CondensedMPC(models.single_integrator(0.1), 10**9, 2), "condensed prediction matrices"),
        (lambda: models.single_integrator(0.1, dim=10**30), "dim must be in 1..1000"),
        (lambda: dmpc.simulate(MPC, A3, X0, 3, hooks=print), "hooks must be a sequence of callables"),
    ],
    ids=["u_bounds-strings", "ragged-topology", "leader-changes-shape", "load-42", "unknown-solver", "huge-x0",
         "huge-horizon", "huge-dim", "hooks-a-callable"],
)  # fmt: skip
def test_the_raw_tracebacks_of_the_issue_are_named_errors(call, match):
    with pytest.raises(DMPCError, match=match) as err:
        call()
    assert isinstance(err.value, (ValueError, TypeError))
