"""Property tests: the array engine equals the per-agent loop (the reference semantics) on random teams.

Each example draws a team (integrator models in either form, horizons, input, rate and soft or hard
state bounds, one to three switching graphs with random weights, a leader with pinning and preview or not,
formation offsets, a lossy, delayed, bursty or noisy channel with statistics, dropouts and rejoins, plan
exchange, ``max_age``, a matched disturbance with its estimate) and runs it for 200 steps on both
engines with the same exact solver: DAQP per agent on both sides (the agents' own workspaces), and the
compiled kernel on both sides (``strategy="batched"``: the Batched strategy per step against the array
engine's batched kernel).  The QPs are strictly convex, so both engines compute the same unique optimum;
the trajectories must agree within 1e-9, the statuses, fallbacks and graph indices exactly, and the
channel's statistics (which message each agent used, how old, whether it was new) exactly: a seeded
lossy channel loses the same messages in both engines.

Some random closed loops amplify rounding (a short positional horizon with soft state bounds can
oscillate with a growing amplitude): there no two implementations agree to 1e-9 after 200 steps,
since a matrix product over the team and one per agent differ in the last bit.  When the engines differ
by more than 1e-9, the example is kept only if the per-agent loop itself, started 1e-13 away, stays
within 1e-9 of its own run; otherwise the loop is not one on which equality to 1e-9 means anything, and
the example is discarded (``hypothesis.reject``, counted as an event).
"""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import HealthCheck, event, given, reject, settings
from hypothesis import strategies as st

import dmpc
from dmpc import graphs, models

EXACT = 1e-9
STEPS = 200


@st.composite
def teams(draw):
    """A random team and the options of its run (everything the array engine takes)."""
    N = draw(st.integers(2, 6))
    kind = draw(st.sampled_from(["si", "di", "di2"]))
    T = 0.1
    model = {"si": models.single_integrator(T), "di": models.double_integrator(T),
             "di2": models.double_integrator(T, dim=2)}[kind]  # fmt: skip
    form = draw(st.sampled_from(["incremental", "positional"]))
    Hp = draw(st.integers(2, 7))
    Hu = draw(st.integers(1, Hp))
    m = model.m
    u_max = draw(st.floats(0.3, 3.0))
    du_max = draw(st.floats(0.05, 1.0))
    state_box = draw(st.booleans()) and kind != "si"
    x_bounds = (-np.full(model.n, 8.0), np.full(model.n, 8.0)) if state_box else None
    soft = draw(st.booleans())  # hard state bounds can make a QP infeasible: both engines fall back alike
    mpc = dmpc.CondensedMPC(model, Hp, Hu, u_bounds=(-u_max, u_max), du_bounds=(-du_max, du_max),
                            x_bounds=x_bounds, form=form, soft_state=soft)  # fmt: skip
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    n_graphs = draw(st.integers(1, 3))
    mats = []
    for _ in range(n_graphs):
        a = (rng.random((N, N)) < 0.5) * rng.uniform(0.2, 2.0, (N, N))
        np.fill_diagonal(a, 0.0)
        mats.append(a)
    periodic, dwell = draw(st.booleans()), draw(st.integers(1, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # graphs without spanning trees are part of the draw
        topology = graphs.periodic(mats, dwell=dwell) if periodic else graphs.random_switching(mats, seed=seed)
    x0 = rng.uniform(-5.0, 5.0, (N, model.n))
    options = {"u0": rng.uniform(-0.5 * u_max, 0.5 * u_max, (N, m)), "weighted": draw(st.booleans()),
               "exchange": draw(st.sampled_from(["state", "plan"]))}  # fmt: skip
    p = model.p
    if draw(st.booleans()):
        pin = (rng.random(N) < 0.5) * rng.uniform(0.5, 2.0, N)
        pin[rng.integers(N)] = 1.0
        w, amp = rng.uniform(0.2, 1.0), rng.uniform(-2.0, 2.0, p)
        options.update(leader=lambda t, w=w, amp=amp: amp * np.sin(w * t), pinning=pin,
                       leader_preview=draw(st.booleans()))  # fmt: skip
    if draw(st.booleans()):
        options["offsets"] = rng.normal(size=(N, p))
    if draw(st.booleans()):
        loss = draw(st.sampled_from([0.0, 0.1, 0.3, 0.5]))
        bursts = {}
        if draw(st.booleans()):
            bursts = {"burst_enter": 0.1, "burst_exit": 0.4, "burst_loss": 0.8}
        noise = draw(st.sampled_from([0.0, 0.0, 0.01]))
        options["channel"] = dmpc.Channel(loss, draw(st.integers(0, 3)), seed=seed, noise=noise, stats=True,
                                          **bursts)  # fmt: skip
    if draw(st.booleans()):
        out = {}
        for i in rng.choice(N, size=min(N, 2), replace=False).tolist():
            leave = int(rng.integers(0, 120))
            out[i] = (leave, leave + int(rng.integers(1, 60))) if rng.random() < 0.7 else leave
        options["dropout"] = out
    if draw(st.booleans()):
        options["max_age"] = draw(st.integers(0, 5))
    if draw(st.booleans()):
        d = rng.uniform(-0.1, 0.1, (N, m))
        options.update(disturbance=lambda t, x, d=d: d, estimate_disturbance=draw(st.booleans()))
    return mpc, topology, x0, options


def _runs(mpc, topology, x0, options, solver=None, strategy=None):
    options = dict(options)
    kw = {"channel": options.pop("channel", None), "strategy": strategy, "progress": False}
    team = dmpc.TeamOptions(solver=solver, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # spanning-tree and fallback warnings: the same on both sides
        arrays = dmpc.simulate(mpc, topology, x0, STEPS, team, engine="arrays", **kw)
        agents = dmpc.simulate(mpc, topology, x0, STEPS, team, engine="agents", **kw)
        if _gap(arrays, agents) > EXACT:
            shaken = dmpc.simulate(mpc, topology, x0 + 1e-13, STEPS, team, engine="agents", **kw)
            if _gap(shaken, agents) > EXACT:
                event("discarded: the closed loop amplifies a 1e-13 change beyond 1e-9")
                reject()
    return arrays, agents


def _gap(a, b) -> float:
    """Largest difference of two runs' states and inputs (NaN where both are NaN counts as equal)."""
    return max(float(np.nanmax(np.abs(getattr(a, k) - getattr(b, k)), initial=0.0)) for k in ("x", "u"))


def assert_same_run(arrays, agents, *, iterations: bool = True) -> None:
    """The whole record of two runs: trajectories within EXACT, the discrete record and statistics exactly.

    Iteration counts are the solver's path, not its answer: vectors that differ in the last bit (a matrix
    product over the team against one per agent) can take another path through a degenerate vertex
    (two rows active at one bound) to the same optimum, so they must agree in 95% of the decisions.
    """
    assert arrays.meta["engine"] == "arrays" and agents.meta["engine"] == "agents"
    for name in ("x", "y", "u", "du"):
        a, b = getattr(arrays, name), getattr(agents, name)
        assert a.shape == b.shape
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{name}: NaN pattern")
        np.testing.assert_allclose(a, b, rtol=0, atol=EXACT, err_msg=name)
    for name in ("status", "fallback", "graph_index"):
        np.testing.assert_array_equal(getattr(arrays, name), getattr(agents, name), err_msg=name)
    if iterations:
        assert np.mean(arrays.iterations == agents.iterations) >= 0.95
    assert arrays.status.dtype == agents.status.dtype
    assert sorted(arrays.extras) == sorted(agents.extras)
    for name, value in agents.extras.items():
        np.testing.assert_array_equal(np.asarray(arrays.extras[name]), np.asarray(value), err_msg=name)
    for key in ("excluded", "dropout", "x0", "controller", "topology", "channel", "pinning"):
        np.testing.assert_equal(arrays.meta[key], agents.meta[key], err_msg=key)


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(teams())
def test_array_engine_equals_per_agent_daqp(team):
    """DAQP per agent on both sides: the same solver calls on the same QPs (to rounding)."""
    arrays, agents = _runs(*team, solver="daqp")
    assert_same_run(arrays, agents)


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(teams())
def test_array_engine_equals_the_batched_kernel_strategy(team):
    """The compiled kernel on both sides (the Batched strategy forgets its working sets when the acting set
    changes, the array engine keeps each agent's: the iteration counts may differ, the answers may not)."""
    arrays, agents = _runs(*team, strategy="batched")
    assert_same_run(arrays, agents, iterations=False)
