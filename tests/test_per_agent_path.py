"""The lighter per-agent path computes what the general code computes, number for number.

Each shortcut of the per-agent loop is checked against the general path it stands in for: the
state-exchange reference against :func:`consensus_reference`, the small-vector range test against the
array test, the record maker against the dataclass constructor, the agent's kept output against
``controller.output``; the settle rule keeps its meaning (a non-finite first input falls back, a large
finite one does not).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpc
from dmpc import models
from dmpc.controllers.contract import AgentData, Inbox, StepInfo, settle
from dmpc.controllers.mpc.reference import StateLift, _state_reference, consensus_reference, output_reference
from dmpc.frozen import maker
from dmpc.messages import StateMessage
from dmpc.validation import MAX_MAGNITUDE, in_range

floats = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


def _oracle(columns, weights):
    """The reference's definition, spelled out: per output entry, ``t = c[0] * w[0]``, then ``t = t + c[i] * w[i]``
    for ``i = 1, 2, ...`` (own value, neighbours in order, leader last), divided by the weights summed the same
    way; floats one operation at a time, no library sum."""
    mass = weights[0]
    for i in range(1, len(weights)):
        mass = mass + weights[i]
    out = []
    for col in columns:
        t = col[0] * weights[0]
        for i in range(1, len(col)):
            t = t + col[i] * weights[i]
        out.append(t / mass)
    return out


def _close_to_exact(got, columns, weights):
    """The sums left to right are within k ulps of the exact rational value (a check of the definition's use)."""
    mass = sum(Fraction(w) for w in weights)
    for g, col in zip(got, columns):
        exact = sum(Fraction(a) * Fraction(w) for a, w in zip(col, weights)) / mass
        assert abs(Fraction(g) - exact) <= len(col) * 2**-50 * max(1, abs(exact), *map(abs, col))


@settings(max_examples=200, deadline=None)
@given(k=st.integers(0, 12), p=st.integers(1, 3), pinned=st.booleans(), unit=st.booleans(), data=st.data())
def test_state_reference_is_consensus_reference_bit_for_bit(k, p, pinned, unit, data):
    """The per-agent shortcut (Python floats) and the general path (arrays) give the same bits, which are the
    definition's: rounded products summed left to right in the inbox's order (no BLAS: the same on any machine)."""
    own = np.array(data.draw(st.lists(floats, min_size=p, max_size=p)))
    ys = [data.draw(st.lists(floats, min_size=p, max_size=p)) for _ in range(k)]
    w = [1.0] * k if unit else data.draw(st.lists(st.floats(0.0, 5.0), min_size=k, max_size=k))
    y0 = data.draw(st.lists(floats, min_size=p, max_size=p))
    b = (1.0 if unit else data.draw(st.floats(0.1, 5.0))) if pinned else 0.0
    leader = StateMessage(-1, 0, tuple(y0)) if pinned else None
    order = data.draw(st.permutations(range(k)))  # the inbox's order is the sums' order
    inbox = Inbox(0, 0.0, {j + 1: (w[j], StateMessage(j + 1, 0, tuple(ys[j]), output=None)) for j in order})
    fast = _state_reference(own, inbox, leader, b)
    ws, rows = [w[j] for j in order], [ys[j] for j in order]
    general = consensus_reference(own, np.array(rows).reshape(k, p), np.array(ws), np.array(y0) if pinned else None, b)
    assert fast is not None
    assert np.array(fast).tobytes() == general.tobytes()  # the same float operations: equal bits, not just close
    columns = list(zip(own.tolist(), *rows, *([y0] if pinned else [])))
    weights = [1.0, *ws, *([b] if pinned else [])]
    assert fast == _oracle(columns, weights)
    _close_to_exact(fast, columns, weights)


@settings(max_examples=100, deadline=None)
@given(k=st.integers(0, 6), Hp=st.integers(1, 4), data=st.data())
def test_trajectory_reference_is_the_definition_per_prediction_step(k, Hp, data):
    """Predicted trajectories (k, Hp, p) and a leader preview (Hp, p): each entry by the definition."""
    p = 2
    traj = st.lists(st.lists(floats, min_size=p, max_size=p), min_size=Hp, max_size=Hp)
    own = np.array(data.draw(traj))
    others = np.array([data.draw(traj) for _ in range(k)]).reshape(k, Hp, p)
    w = data.draw(st.lists(st.floats(0.0, 5.0), min_size=k, max_size=k))
    preview = np.array(data.draw(traj))
    got = consensus_reference(own, others, np.array(w), preview, 2.0)
    for h in range(Hp):
        columns = list(zip(own[h].tolist(), *others[:, h].tolist(), preview[h].tolist()))
        assert got[h].tolist() == _oracle(columns, [1.0, *w, 2.0])
    held = consensus_reference(own[0], others[:, 0] if k else np.zeros((0, p)), np.array(w), preview, 2.0)
    assert held.shape == (Hp, p)  # a constant own value against a preview: one reference per step
    for h in range(Hp):
        columns = list(zip(own[0].tolist(), *others[:, 0].tolist(), preview[h].tolist()))
        assert held[h].tolist() == _oracle(columns, [1.0, *w, 2.0])


def test_reference_refuses_weights_that_are_not_one_per_neighbour():
    from dmpc.errors import DimensionError

    with pytest.raises(DimensionError, match=r"weights must hold one weight per neighbour, shape \(2,\)"):
        consensus_reference(np.zeros(2), np.zeros((2, 2)), np.ones(3))
    with pytest.raises(DimensionError, match="got 1 weights"):
        consensus_reference(np.zeros(2), np.zeros((2, 2)), np.ones(1))


def test_reference_of_huge_values_is_the_sums_infinity_never_an_exception():
    """Sums beyond the float range give the infinity (or NaN) that the loop's non-finite policy handles."""
    huge = np.array([1e308, -1e308])
    ref = consensus_reference(huge, np.array([[1e308, -1e308]]))
    assert ref.tolist() == [np.inf, -np.inf]
    inbox = Inbox(0, 0.0, {1: (1.0, StateMessage(1, 0, (1e308, -1e308)))})
    assert _state_reference(huge, inbox) == ref.tolist()
    assert np.isnan(consensus_reference(np.array([np.inf]), np.array([[-np.inf]]))).all()


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_state_lift_is_the_products_summed_left_to_right(data):
    """``L r`` entry by entry, over the nonzero entries of each row of ``L``; a selection gives the entries."""
    n, p = data.draw(st.integers(1, 5)), data.draw(st.integers(1, 3))
    L = np.array(data.draw(st.lists(st.lists(st.sampled_from([0.0, 1.0, -0.5, 2.5, 1e-3]), min_size=p, max_size=p),
                                    min_size=n, max_size=n)))  # fmt: skip
    r = data.draw(st.lists(floats, min_size=p, max_size=p))
    lift = StateLift(L)
    want = []
    for row in L.tolist():
        terms = [c * x for c, x in zip(row, r) if c != 0.0]
        t = terms[0] if terms else 0.0
        for term in terms[1:]:
            t = t + term
        want.append(t)
    assert lift.values(r) == want
    assert lift(np.array(r)).tolist() == want
    assert lift(np.array([r, r])).tolist() == [want, want]
    np.testing.assert_allclose(lift.values(r), L @ np.array(r), rtol=1e-12, atol=1e-9)  # numpy's product, to rounding
    select = np.zeros((4, 2))
    select[0, 0] = select[1, 1] = 1.0  # positions of a double integrator
    assert StateLift(select)._select == (0, 1, -1, -1)
    assert StateLift(select).values([-0.5, 3.0]) == [-0.5, 3.0, 0.0, 0.0]
    traj = np.array([[-0.0, 3.0], [1.5, -2.0]])
    assert (
        StateLift(select)(traj).tobytes()
        == np.array([StateLift(select).values(row) for row in traj.tolist()]).tobytes()
    )


def test_state_reference_leaves_other_cases_to_the_general_path():
    own = np.array([1.0, 2.0])
    assert _state_reference(own, Inbox(0, 0.0, {})) == [1.0, 2.0]  # no neighbours: its own output
    odd = {1: (1.0, StateMessage(1, 0, (1.0, 2.0, 3.0)))}  # a sender of another output size
    assert _state_reference(own, Inbox(0, 0.0, odd)) is None
    assert _state_reference(np.ones((3, 2)), Inbox(0, 0.0, {})) is None  # a trajectory
    # ... and the controller's reference then is the general one (own value, or the general path's error)
    mpc = dmpc.CondensedMPC(models.single_integrator(0.1, dim=2), Hp=4, Hu=2)
    agent = AgentData(0, own, np.zeros(2))
    assert np.array_equal(output_reference(mpc, agent, Inbox(0, 0.0, {})), own)
    with pytest.raises(ValueError):
        output_reference(mpc, agent, Inbox(0, 0.0, odd))


@pytest.mark.parametrize(
    "values",
    [[0.0], [1.0, -2.0], [np.nan, 1.0], [1.0, np.inf], [-np.inf], [MAX_MAGNITUDE, -MAX_MAGNITUDE],
     [np.nextafter(MAX_MAGNITUDE, np.inf)], [2e150, 0.0], [], list(range(16)), [1e300] * 17],
)  # fmt: skip
def test_small_vector_range_test_is_the_array_test(values):
    def expected(arr: np.ndarray) -> bool:  # the definition, on Python floats
        return all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE for v in arr.astype(float).ravel().tolist())

    arr = np.asarray(values, dtype=float)
    assert in_range(arr) is expected(arr)  # the small-vector path
    assert in_range(np.tile(arr, (2, 1))) is expected(arr)  # the array path
    # float32: 1e150 and beyond overflow to inf, which is never in range (on either path)
    assert in_range(arr.astype(np.float32)) is expected(arr.astype(np.float32))
    assert in_range(np.tile(arr.astype(np.float32), (2, 1))) is expected(arr.astype(np.float32))


def test_record_maker_builds_the_dataclass_object():
    from dmpc.agent import StepRecord

    make = maker(StepRecord)
    args = (np.ones(2), np.zeros(2), "solved", 0.1, 3, False, {"a": 1.0})
    made, built = make(*args), StepRecord(*args)
    assert type(made) is StepRecord
    for f in dataclasses.fields(StepRecord):
        assert getattr(made, f.name) is getattr(built, f.name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.status = "x"  # type: ignore[misc]
    with pytest.raises(TypeError, match="missing 5 required positional arguments: 'status', 'solve_time'"):
        make(1, 2)
    with pytest.raises(TypeError, match="takes 7 positional arguments but 8 were given"):
        make(*args, None)
    msg = StateMessage.from_arrays(3, 4, np.array([1.0, 2.0]), None, 0.4, output=np.array([1.0]), kind="k")
    assert msg == StateMessage(3, 4, (1.0, 2.0), None, 0.4, (1.0,), None, "k", {})


def test_record_maker_refuses_what_it_cannot_build():
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: int

    @dataclasses.dataclass(slots=True)
    class NotFrozen:
        a: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        a: int

        def __post_init__(self) -> None:
            raise ValueError("checked")

    for cls in (NoSlots, NotFrozen, Checked):
        with pytest.raises(TypeError, match="frozen, slotted dataclass"):
            maker(cls)


def test_agent_output_is_kept_per_state_and_read_only():
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2)
    agent = dmpc.Agent(0, mpc, x0=[1.0, 2.0, 3.0, 4.0])
    y = agent.y
    assert np.array_equal(y, mpc.model.C @ agent.x) and agent.y is y
    with pytest.raises(ValueError, match="read-only"):
        y[0] = 5.0
    agent.x = np.array([5.0, 6.0, 0.0, 0.0])  # a new state: a new output
    assert np.array_equal(agent.y, [5.0, 6.0])
    assert agent.message(1).output == (5.0, 6.0)


class _Plan:
    def __init__(self, u):
        self.first_input = np.asarray(u, dtype=float)


class _Controller:
    def fallback(self, agent):
        return "fallback"


@pytest.mark.parametrize(
    ("u", "success", "usable"),
    [([1.0, 2.0], True, True), ([1e200, 1e200], True, True), ([np.nan, 0.0], True, False), ([0.0, np.inf], True, False),
     ([1.0, 2.0], False, False)],
)  # fmt: skip
def test_settle_falls_back_exactly_on_a_failed_or_non_finite_plan(u, success, usable):
    agent = AgentData(0, np.zeros(2), np.zeros(2))
    plan = _Plan(u)
    decision = settle(_Controller(), agent, None, plan, StepInfo("solved" if success else "failed", success))
    assert decision.fallback is (not usable)
    assert decision.plan is (plan if usable else "fallback")
    assert settle(_Controller(), agent, None, None, StepInfo("solved", True)).plan == "fallback"


@pytest.mark.parametrize("first", [np.array([1.0, np.nan]), np.array([np.inf, 0.0]), [1.0, 2.0], (np.nan,),
                                   np.array([1.0, 2.0], dtype=np.float32), np.array([[1.0, np.nan]])])  # fmt: skip
def test_settle_reads_any_first_input_form(first):
    expected = all(math.isfinite(v) for v in np.asarray(first, dtype=float).reshape(-1))
    decision = settle(_Controller(), AgentData(0, np.zeros(2), np.zeros(2)), None, _Plan(first),
                      StepInfo("solved", True))  # fmt: skip
    assert decision.fallback is (not expected)


_edge = st.sampled_from([0.0, 1.0, -3.5, 1e150, -1e150, 1e154, 1.3e154, 1.35e154, 1e200, -1e300, 1.7e308,
                         math.inf, -math.inf, math.nan])  # fmt: skip


@functools.cache
def _bounded_workspace():
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=10, Hu=5, u_bounds=(-1.0, 1.0),
                            du_bounds=(-0.2, 0.2))  # fmt: skip
    assert (mpc.nz, mpc.nc) == (10, 20)
    return mpc.workspace(solver="daqp")


@settings(max_examples=400, deadline=None)
@given(q=st.lists(_edge, min_size=10, max_size=10), lo=st.lists(_edge, min_size=20, max_size=20),
       hi=st.lists(_edge, min_size=20, max_size=20))  # fmt: skip
def test_workspace_refuses_exactly_the_vectors_usable_qp_vectors_refuses(q, lo, hi):
    # the per-agent check (Python floats, no floating-point flags) and the array engine's (numpy, batched)
    from dmpc.controllers.contract import NONFINITE_STATUS
    from dmpc.controllers.mpc.workspace import usable_qp_vectors

    ws = _bounded_workspace()
    q, lo, hi = np.array(q), np.array(lo), np.array(hi)
    expected = bool(usable_qp_vectors(q, lo, hi))
    batched = usable_qp_vectors(q[None], lo[None], hi[None])[0]
    assert batched == expected
    with np.errstate(all="raise"):  # the check itself raises no floating-point error
        _, info = ws.solve_vectors(q, lo, hi)
    assert (info.status == NONFINITE_STATUS) is (not expected)


@functools.cache
def _scaled_team(scale):
    C = np.array([[scale, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])  # an output that scales a state up
    mpc = dmpc.CondensedMPC(models.LinearModel(np.eye(4), np.ones((4, 1)), 0.1, C), Hp=3, Hu=1)
    return [dmpc.Agent(i, mpc, x0=np.zeros(4)) for i in range(6)]


@settings(max_examples=300, deadline=None)
@given(
    rows=st.lists(st.lists(_edge, min_size=4, max_size=4), min_size=1, max_size=6),
    scale=st.sampled_from([1.0, 1e10]),
    shared=st.booleans(),
)
def test_team_range_check_is_each_agents_check(rows, scale, shared):
    """Each agent's own check, with each agent's output computed alone or the team's in one call (``shared``);
    the outputs computed are kept by their agents, the bits of their own computation, read-only."""
    from dmpc.loop import _all_in_range, _output_in_range

    agents = _scaled_team(scale)[: len(rows)]
    states = [np.array(r) for r in rows]
    with np.errstate(over="ignore", invalid="ignore"):  # a huge state's output overflows in both checks alike
        expected = all(in_range(x) and _output_in_range(a, x) for a, x in zip(agents, states))
        assert _all_in_range(agents, states, True, agents[0].controller if shared else None) is expected
        if expected:
            for a, x in zip(agents, states):
                a.x = x
                assert a.y.tobytes() == np.asarray(a.controller.output(x), dtype=float).tobytes()
                assert not a.y.flags.writeable


def test_held_outputs_are_numpys_tile():
    from dmpc.controllers.mpc.reference import _held

    y = np.array([0.1, -2.7])
    assert np.array_equal(_held(y, 6), np.tile(y, (6, 1))) and _held(y, 6).flags.c_contiguous


def test_step_vectors_buffers_survive_copies_and_pickles():
    import copy
    import pickle

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=5, Hu=2, u_bounds=(-1.0, 1.0))
    x, u, r = np.array([1.0, 2.0, 0.5, -0.5]), np.array([0.1, 0.2]), np.array([3.0, 3.0, 0.0, 0.0])
    expected = [v.copy() for v in mpc.step_vectors(x, u, r)]
    for other in (pickle.loads(pickle.dumps(mpc)), copy.deepcopy(mpc), copy.copy(mpc)):
        other.step_vectors(2 * x, u, r)  # a call with other inputs between: nothing stale is kept
        for got, want in zip(other.step_vectors(x, u, r), expected):
            assert np.array_equal(got, want)
        assert np.array_equal(
            other.step_vectors(x, u, np.tile(r, (5, 1)))[0], mpc.step_vectors(x, u, np.tile(r, (5, 1)))[0]
        )


def _small_scheduler(hooks=(), **options):
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.transports import InProcessBus

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2, u_bounds=(-1.0, 1.0))
    run = prepare_run(mpc, dmpc.graphs.ring(5), np.arange(20.0).reshape(5, 4), 3,
                      dmpc.TeamOptions(solver="daqp", **options))  # fmt: skip
    sched = Scheduler(run.team, InProcessBus(None, N=5), hooks=hooks)
    sched.start()
    return sched


def test_the_collector_waits_for_the_end_of_a_step_and_is_restored():
    import gc

    collections = []

    def count(phase, info):
        if phase == "start":
            collections.append(info["generation"])

    def cyclic_garbage(step, agent, decision):  # a hook that makes cycles and asks the collector to run
        for _ in range(3000):
            a = []
            a.append(a)

    sched = _small_scheduler(hooks=[cyclic_garbage])
    gc.callbacks.append(count)
    try:
        assert gc.isenabled()
        sched.step(0)
        assert collections == [] and gc.isenabled()  # 15,000 cycles made in the step: no collection inside it
        gc.collect()
        assert collections  # after the step, the collector runs as before
        gc.disable()  # a caller that holds the collector off keeps it off
        try:
            sched.step(1)
            assert not gc.isenabled()
        finally:
            gc.enable()
    finally:
        gc.callbacks.remove(count)


def test_the_collector_is_restored_when_a_step_raises():
    import gc

    def failing(step, agent, decision):
        raise RuntimeError("a hook failed")

    sched = _small_scheduler(hooks=[failing])
    with pytest.raises(RuntimeError, match="a hook failed"):
        sched.step(0)
    assert gc.isenabled()


@settings(max_examples=150, deadline=None)
@given(rows=st.lists(st.lists(_edge, min_size=1, max_size=5), min_size=0, max_size=6))
def test_stacked_range_check_of_vectors_of_several_sizes_is_each_vectors_check(rows):
    from dmpc.loop import _stack_in_range

    vectors = [np.array(r, dtype=float) for r in rows]
    assert _stack_in_range(vectors) is all(in_range(v) for v in vectors)


def test_stacked_range_check_reads_scalars_one_by_one():
    from dmpc.loop import _stack_in_range

    assert _stack_in_range([np.array(1.0), np.array([2.0, 3.0])]) is True
    assert _stack_in_range([np.array(np.nan), np.array([2.0, 3.0])]) is False


_plant_values = st.one_of(_edge, st.sampled_from([-0.0, 0.0, 5e-324, -1e300, 1e300, math.nan, math.inf]))


@settings(max_examples=150, deadline=None)
@given(data=st.data(), K=st.integers(0, 6), dt=st.sampled_from([0.1, 0.05, 0.2]))
def test_linear_plant_rows_are_one_call_per_agent_bit_for_bit(data, K, dt):
    from dmpc.plants.linear import LinearPlant

    plant = LinearPlant(models.double_integrator(0.1, dim=2))
    xs = [np.array(data.draw(st.lists(_plant_values, min_size=4, max_size=4))) for _ in range(K)]
    us = [np.array(data.draw(st.lists(_plant_values, min_size=2, max_size=2))) for _ in range(K)]
    with np.errstate(all="ignore"):  # NaN, infinities and overflows propagate alike in both forms
        rows = plant.step_rows(0.0, dt, xs, us)
        one_by_one = [plant.step(0.0, dt, x, u) for x, u in zip(xs, us)]
    assert [r.tobytes() for r in rows] == [r.tobytes() for r in one_by_one]


def test_linear_plant_rows_word_a_bad_vector_as_one_call_does():
    from dmpc.errors import DimensionError
    from dmpc.plants.linear import LinearPlant

    plant = LinearPlant(models.double_integrator(0.1, dim=2))
    with pytest.raises(DimensionError, match="x must have shape"):
        plant.step_rows(0.0, 0.1, [np.zeros(4), np.zeros(3)], [np.zeros(2), np.zeros(2)])
    with pytest.raises(DimensionError, match="one vector per agent"):
        plant.step_rows(0.0, 0.1, [np.zeros(4)], [])
    rows = plant.step_rows(0.0, 0.1, [[1.0, 0.0, 0.0, 0.0]], [np.array([1, 0])])  # a list, integers: converted
    assert np.array_equal(rows[0], plant.step(0.0, 0.1, np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0])))


def test_team_plant_steps_a_shared_plant_by_rows_and_others_one_by_one():
    from dmpc.plants.base import AgentPlants
    from dmpc.plants.linear import LinearPlant

    calls = []

    class Rows(LinearPlant):  # counts the calls of either form
        def step(self, t, dt, x, u):
            calls.append("step")
            return super().step(t, dt, x, u)

        def step_rows(self, t, dt, xs, us):
            calls.append("rows")
            return super().step_rows(t, dt, xs, us)

    class OwnStep(LinearPlant):  # overrides step alone: its step_rows would skip it
        def step(self, t, dt, x, u):
            calls.append("own")
            return super().step(t, dt, x, u) + 1.0

    model = models.double_integrator(0.1, dim=2)
    rng = np.random.default_rng(3)
    xs, us = list(rng.normal(size=(5, 4))), list(rng.normal(size=(5, 2)))
    expected = [model.A @ x + model.B @ u for x, u in zip(xs, us)]
    out = AgentPlants([Rows(model)] * 5).step(0.0, 0.1, xs, us)
    assert calls == ["rows"]  # one shared plant: one call of its rows
    calls.clear()
    each = AgentPlants([Rows(model) for _ in range(5)]).step(0.0, 0.1, xs, us)
    assert calls == ["step"] * 5  # five plants: one call each
    assert all(a.tobytes() == b.tobytes() == c.tobytes() for a, b, c in zip(out, each, expected))
    calls.clear()
    own = AgentPlants([OwnStep(model)] * 5).step(0.0, 0.1, xs, us)
    assert calls == ["own"] * 5 and all(np.array_equal(a, b + 1.0) for a, b in zip(own, expected))


def test_checked_plant_states_are_the_plants_own_arrays_or_a_named_error():
    from dmpc.errors import DimensionError
    from dmpc.plants.base import check_states

    states = [np.zeros(4), np.ones(2)]
    assert check_states("plant.step", states, [4, 2]) is states  # float vectors of the right sizes: as they are
    converted = check_states("plant.step", ([0, 1], np.ones(2)), [2, 2])  # anything else: converted, checked
    assert converted[0].dtype == np.float64 and np.array_equal(converted[0], [0.0, 1.0])
    with pytest.raises(DimensionError, match=r"state of shape \(3,\) for agent 1, expected \(2,\)"):
        check_states("plant.step", [np.zeros(4), np.ones(3)], [4, 2])
    with pytest.raises(DimensionError, match="returned 1 states for 2 agents"):
        check_states("plant.step", [np.zeros(4)], [4, 2])


def test_record_columns_are_numpys_stack_of_the_vectors():
    from dmpc.record import StepLog

    rng = np.random.default_rng(5)
    rows = [rng.normal(size=3) for _ in range(7)] + [np.array([np.nan, -0.0, np.inf])]
    log = object.__new__(StepLog)  # the column builder alone
    assert log._column(rows, 3).tobytes() == np.array(rows).tobytes()
    assert log._column(rows, None) is rows and log._column([], 3) == []
    scalars = [np.array(1.5), np.array(2.5)]  # one value per agent (size 1): numpy's general conversion
    assert np.array_equal(log._column(scalars, 1), [[1.5], [2.5]])


@settings(max_examples=60, deadline=None)
@given(data=st.data(), pinned=st.booleans(), exchange=st.sampled_from(["state", "plan"]))
def test_reference_from_an_agents_kept_output_is_the_reference_of_its_data(data, pinned, exchange):
    """An :class:`~dmpc.Agent` gives the reference its kept output ``y``; bare :class:`AgentData` (no output kept)
    has it computed: the same references, bit for bit, also after the agent's state was replaced."""
    C = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, -0.25]])  # not a selection: a real product
    mpc = dmpc.CondensedMPC(models.LinearModel(np.eye(4), np.ones((4, 2)), 0.1, C), Hp=3, Hu=2)
    values = st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4)
    agent = dmpc.Agent(0, mpc, x0=data.draw(values), pinning=1.0 if pinned else 0.0, exchange=exchange)
    others = [StateMessage.from_arrays(j, 0, np.array(data.draw(values)), output=C @ np.array(data.draw(values)))
              for j in (1, 2)]  # fmt: skip
    leader = StateMessage.from_arrays(-1, 0, np.array(data.draw(st.lists(st.floats(-10, 10), min_size=2, max_size=2))))
    inbox = Inbox(0, 0.0, {1: (1.0, others[0]), 2: (0.5, others[1])}, leader if pinned else None)
    for _ in range(2):
        bare = AgentData(agent.id, agent.x, agent.u_prev, agent.plan, None, agent.pinning, agent.offsets, exchange)
        kept, computed = mpc.reference(agent, inbox), mpc.reference(bare, inbox)
        assert kept.tobytes() == computed.tobytes()
        agent.x = np.array(data.draw(values))  # a new state: its output is computed anew


def test_reference_of_an_agent_for_another_controller_uses_that_controllers_output():
    """A controller building the reference of an agent that is not its own reads its own output map, not the
    output the agent kept from its controller."""
    C2 = np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 3.0, 0.0, 0.0]])  # other multiples of the positions
    own = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=3, Hu=2)
    other = dmpc.CondensedMPC(models.LinearModel(own.model.A, own.model.B, 0.1, C2), Hp=3, Hu=2)
    agent = dmpc.Agent(0, own, x0=[1.0, 2.0, 3.0, 4.0])
    assert np.array_equal(agent.y, [1.0, 2.0])  # kept by its own controller
    inbox = Inbox(0, 0.0, {1: (1.0, StateMessage.from_arrays(1, 0, np.zeros(4), output=np.zeros(2)))})
    bare = AgentData(0, agent.x, agent.u_prev)
    assert other.reference(agent, inbox).tobytes() == other.reference(bare, inbox).tobytes()


def test_a_steps_broadcasts_are_decided_together_before_anyone_asks():
    sched = _small_scheduler()  # started: the start's broadcasts published
    latest = sched.transport._latest
    assert all(latest[i]._in_range is True for i in range(5))
    sched.step(0)
    sent = [latest[i] for i in range(5)]
    assert [m.step for m in sent] == [1] * 5 and all(m._in_range is True for m in sent)


def _eager_shift(w: np.ndarray, form: str) -> np.ndarray:
    """The shifted decision written out independently: ``[w[1:], 0]`` (incremental) or ``[w[1:], w[-1]]``."""
    return np.concatenate([w[1:], np.zeros((1, w.shape[1])) if form == "incremental" else w[-1:]], axis=0)


@pytest.mark.parametrize("form", ["incremental", "positional"])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_a_shifted_plan_forms_its_decision_when_read_with_the_eager_numbers(form, data):
    ctrl = dmpc.CondensedMPC(models.double_integrator(0.1), 6, 3, form=form, u_bounds=(-1.0, 1.0))
    w = np.array(data.draw(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3)))[:, None]
    x, u = np.array([0.5, -0.2]), np.array([0.1])
    plan = ctrl.plan_from(x, u, w)
    once = plan.shifted(x, u)
    twice = once.shifted(x, u)  # a shift of a shift: formed from the first when read
    expected = _eager_shift(w, form)
    assert once.decision.tobytes() == expected.tobytes()
    assert once.decision is once.decision  # formed once
    assert twice.decision.tobytes() == _eager_shift(expected, form).tobytes()
    assert twice.first_input.tobytes() == ctrl.first_input(u, _eager_shift(expected, form)).tobytes()


def test_a_shifted_plan_read_first_through_its_states_or_a_copy_is_the_eager_one():
    import copy
    import pickle

    ctrl = dmpc.CondensedMPC(models.double_integrator(0.1), 6, 3, u_bounds=(-1.0, 1.0))
    w = np.array([[0.3], [-0.1], [0.2]])
    x, u = np.array([0.5, -0.2]), np.array([0.1])
    expected = _eager_shift(w, "incremental")
    states = ctrl.Px @ x + ctrl.Pu @ u + ctrl.Pd @ expected.reshape(-1)
    assert np.array_equal(ctrl.plan_from(x, u, w).shifted(x, u).states.reshape(-1), states)
    for clone in (copy.copy, copy.deepcopy, lambda p: pickle.loads(pickle.dumps(p))):
        assert np.array_equal(clone(ctrl.plan_from(x, u, w).shifted(x, u)).decision, expected)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_the_fallback_after_later_solves_is_the_shift_of_the_committed_plan(solver):
    """The shifted decision is formed late: the solver's answer it shifts must still hold the committed numbers."""
    from dmpc.agent import Agent

    ctrl = dmpc.CondensedMPC(models.double_integrator(0.1), 6, 3, u_bounds=(-1.0, 1.0), du_bounds=(-0.3, 0.3))
    agent = Agent(0, ctrl, [1.0, 0.0], solver=solver)
    inbox = Inbox(0, 0.0, {})
    decision = agent.decide(inbox)
    committed = np.array(decision.plan.decision, copy=True)
    agent.commit(decision, ctrl.model.step(agent.x, decision.plan.first_input))
    for _ in range(3):  # the workspace solves again (other references) before the fallback is read
        ctrl.decide(agent, np.array([0.3 * _, 0.0]))
    assert ctrl.fallback(agent).decision.tobytes() == _eager_shift(committed, "incremental").tobytes()


def test_a_controller_saved_without_its_state_lift_makes_it_again():
    """A controller pickled before the state lift existed (no ``_lift`` in its state) gets one on loading,
    and its references are those of a controller built now."""
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2)
    state = mpc.__getstate__()
    state.pop("_lift")
    old = dmpc.CondensedMPC.__new__(dmpc.CondensedMPC)
    old.__setstate__(state)
    agent = dmpc.Agent(0, mpc, [1.0, 2.0, 0.5, -0.5])
    inbox = Inbox(0, 0.0, {1: (1.0, StateMessage(1, 0, (3.0, -1.0, 0.0, 0.0), output=(3.0, -1.0)))})
    assert old.reference(agent, inbox).tobytes() == mpc.reference(agent, inbox).tobytes()
    assert mpc.reference(agent, inbox).tolist() == [2.0, 0.5, 0.0, 0.0]


@settings(max_examples=150, deadline=None)
@given(k=st.integers(0, 8), p=st.integers(1, 3), Hp=st.integers(1, 5), unit=st.booleans(), b=st.sampled_from([1.0, 0.3, 2.5]),
       data=st.data())  # fmt: skip
def test_preview_reference_is_the_general_path_bit_for_bit(k, p, Hp, unit, b, data):
    """A pinned agent hearing the leader's preview: the shortcut (the constant part summed once on Python floats)
    gives the general path's bits, which are the definition's at every prediction step."""
    from dmpc.controllers.mpc.reference import general_reference, preview_reference

    mpc = dmpc.CondensedMPC(models.single_integrator(0.1, dim=p), Hp=Hp, Hu=1)
    own = np.array(data.draw(st.lists(floats, min_size=p, max_size=p)))
    ys = [data.draw(st.lists(floats, min_size=p, max_size=p)) for _ in range(k)]
    w = [1.0] * k if unit else data.draw(st.lists(st.floats(0.0, 5.0), min_size=k, max_size=k))
    preview = np.array(data.draw(st.lists(st.lists(floats, min_size=p, max_size=p), min_size=Hp, max_size=Hp)))
    leader = StateMessage.from_arrays(-1, 0, preview[0], output_plan=preview)
    order = data.draw(st.permutations(range(k)))
    inbox = Inbox(0, 0.0, {j + 1: (w[j], StateMessage(j + 1, 0, tuple(ys[j]))) for j in order}, leader)
    agent = AgentData(0, own, np.zeros(p), pinning=b)
    fast = preview_reference(mpc, agent, inbox)
    general = general_reference(mpc, agent, inbox)
    assert fast is not None and fast.shape == (Hp, p)
    assert fast.tobytes() == general.tobytes()
    assert mpc.reference(agent, inbox).tobytes() == general.tobytes()  # the controller takes the shortcut
    ws, rows = [w[j] for j in order], [ys[j] for j in order]
    for h in range(Hp):
        columns = list(zip(own.tolist(), *rows, preview[h].tolist()))
        assert fast[h].tolist() == _oracle(columns, [1.0, *ws, b])


def test_preview_reference_leaves_other_cases_to_the_general_path():
    from dmpc.controllers.mpc.reference import preview_reference

    mpc = dmpc.CondensedMPC(models.single_integrator(0.1, dim=2), Hp=3, Hu=1)
    own = np.array([1.0, 2.0])
    preview = np.arange(6.0).reshape(3, 2)
    leader = StateMessage.from_arrays(-1, 0, preview[0], output_plan=preview)
    inbox = Inbox(0, 0.0, {}, leader)
    assert preview_reference(mpc, AgentData(0, own, np.zeros(2), pinning=1.0), inbox) is not None
    assert preview_reference(mpc, AgentData(0, own, np.zeros(2), pinning=0.0), inbox) is None  # not pinned
    short = StateMessage.from_arrays(-1, 0, preview[0], output_plan=preview[:2])  # not the horizon's length
    assert preview_reference(mpc, AgentData(0, own, np.zeros(2), pinning=1.0), Inbox(0, 0.0, {}, short)) is None
    offsets = np.zeros((1, 2))
    assert preview_reference(mpc, AgentData(0, own, np.zeros(2), pinning=1.0, offsets=offsets), inbox) is None
    plans = AgentData(0, own, np.zeros(2), pinning=1.0, exchange="plan")
    assert preview_reference(mpc, plans, inbox) is None
    odd = Inbox(0, 0.0, {1: (1.0, StateMessage(1, 0, (1.0, 2.0, 3.0)))}, leader)  # a sender of another size
    assert preview_reference(mpc, AgentData(0, own, np.zeros(2), pinning=1.0), odd) is None


_bound = st.sampled_from([0.0, 1.0, -3.5, 1e150, -1e150, 1e200, -1e200, 1e201, -1e250, 1.7e308, math.inf, -math.inf,
                          math.nan])  # fmt: skip


@settings(max_examples=600, deadline=None)
@given(out=st.lists(_edge, min_size=30, max_size=30), lo=st.lists(_bound, min_size=20, max_size=20),
       hi=st.lists(_bound, min_size=20, max_size=20), slack=st.lists(_bound, min_size=0, max_size=2))  # fmt: skip
def test_the_products_proof_of_usable_vectors_implies_the_full_test(out, lo, hi, slack):
    """Where CondensedMPC.decide skips the vectors' test (plain constants, a norm of out below 1e150), it passes."""
    from dmpc.controllers.mpc.condensed import _PROVEN, _plain_constants
    from dmpc.controllers.mpc.workspace import usable_qp_vectors

    out, lo, hi, q_slack = np.array(out), np.array(lo), np.array(hi), np.array(slack, dtype=float)
    with np.errstate(all="ignore"):
        proven = _plain_constants(lo, hi, q_slack) and math.hypot(*out.tolist()) < _PROVEN
        q, lo_k, hi_k = np.concatenate([out[:10], q_slack]), lo - out[10:], hi - out[10:]
        if proven:
            assert usable_qp_vectors(q, lo_k, hi_k)
            assert math.hypot(*q.tolist()) <= math.sqrt(1.7976931348623157e308)
            assert sum(lo_k.tolist()) - sum(hi_k.tolist()) < math.inf  # the workspace's own test, on Python floats


def test_plain_constants_refuse_what_the_proof_cannot_cover():
    from dmpc.controllers.mpc.condensed import _plain_constants

    ok, none = np.array([-1.0, -math.inf]), np.zeros(0)
    assert _plain_constants(ok, np.array([1.0, math.inf]), none)
    assert _plain_constants(ok, np.array([1.0, math.inf]), np.array([1e6]))
    assert not _plain_constants(np.array([math.inf, 0.0]), np.array([1.0, 1.0]), none)  # a lower bound at +inf
    assert not _plain_constants(ok, np.array([-math.inf, 1.0]), none)  # an upper bound at -inf
    assert not _plain_constants(np.array([math.nan, 0.0]), np.array([1.0, 1.0]), none)
    assert not _plain_constants(np.array([-1e201, 0.0]), np.array([1.0, 1.0]), none)  # sums could overflow
    assert not _plain_constants(ok, np.array([1.0, math.inf]), np.array([1e101]))
    assert not _plain_constants(ok, np.array([1.0, math.inf]), np.array([math.inf]))


@pytest.mark.parametrize("scale", [1e140, 1e150, 1e160, 1e200])
def test_decide_with_a_huge_reference_is_the_tested_solve(scale):
    """decide() skips the vectors' test only where it is proved: any reference gives the status the test gives."""
    from dmpc.controllers.contract import NONFINITE_STATUS
    from dmpc.controllers.mpc.workspace import usable_qp_vectors

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=10, Hu=5, u_bounds=(-1.0, 1.0),
                            du_bounds=(-0.2, 0.2))  # fmt: skip
    agent = dmpc.Agent(0, mpc, x0=np.zeros(4), solver="daqp")
    ref = np.array([scale, -scale, 0.0, 0.0])
    with np.errstate(all="ignore"):
        expected = bool(usable_qp_vectors(*mpc.step_vectors(agent.x, agent.u_prev, ref)))
    _, info = mpc.decide(agent, ref)
    assert (info.status == NONFINITE_STATUS) is (not expected)
    _, tested = agent.workspace.solve_vectors(*mpc.step_vectors(agent.x, agent.u_prev, ref))
    assert tested.status == info.status


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_state_lift_of_sums_is_the_lift_of_their_quotient(data):
    """``quotient(total, mass)`` is ``values(total / mass)`` bit for bit: selections (with zero rows or not, of
    one row or more) and general maps, NaN and infinities included."""
    n, p = data.draw(st.integers(1, 5)), data.draw(st.integers(1, 3))
    entries = st.sampled_from([0.0, 1.0]) if data.draw(st.booleans()) else st.sampled_from([0.0, 1.0, -0.5, 2.5])
    L = np.array(data.draw(st.lists(st.lists(entries, min_size=p, max_size=p), min_size=n, max_size=n)))
    total = data.draw(st.lists(st.one_of(floats, st.sampled_from([math.inf, -math.inf, math.nan, 1e308])),
                               min_size=p, max_size=p))  # fmt: skip
    mass = data.draw(st.sampled_from([1.0, 3.0, 7.0, 2.3, 1e-300]))
    lift = StateLift(L)
    got = np.array(lift.quotient(total, mass), dtype=float)
    want = np.array(lift.values([t / mass for t in total]), dtype=float)
    assert got.tobytes() == want.tobytes()


def test_state_lift_pickled_before_its_getter_makes_it_again():
    import pickle

    select = np.zeros((4, 2))
    select[0, 0] = select[1, 1] = 1.0
    lift = StateLift(select)
    state = dict(lift.__dict__)
    state.pop("_pick")
    old = StateLift.__new__(StateLift)
    old.__setstate__(state)
    assert old.quotient([3.0, -1.5], 2.0) == lift.quotient([3.0, -1.5], 2.0) == (1.5, -0.75, 0.0, 0.0)
    assert pickle.loads(pickle.dumps(lift)).quotient([3.0, -1.5], 2.0) == (1.5, -0.75, 0.0, 0.0)


def test_reference_reads_array_outputs_and_missing_outputs_as_the_general_path_does():
    """Messages whose output is an array, or None (the output is the state), give the general path's numbers."""
    from dmpc.controllers.mpc.reference import general_reference

    mpc = dmpc.CondensedMPC(models.single_integrator(0.1, dim=2), Hp=4, Hu=2)
    agent = dmpc.Agent(0, mpc, [1.0, 2.0])
    inboxes = [
        Inbox(0, 0.0, {1: (1.0, StateMessage(1, 0, (3.0, -1.0), output=np.array([3.0, -1.0]))),
                       2: (1.0, StateMessage(2, 0, (0.5, 0.25)))}),
        Inbox(0, 0.0, {1: (1.0, StateMessage(1, 0, (3.0, -1.0))), 2: (2.0, StateMessage(2, 0, (0.5, 0.25)))}),
        Inbox(0, 0.0, {}),
    ]  # fmt: skip
    for inbox in inboxes:
        assert mpc.reference(agent, inbox).tobytes() == general_reference(mpc, agent, inbox).tobytes()


def test_a_controller_saved_before_the_proof_of_usable_vectors_makes_it_again():
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2, u_bounds=(-1.0, 1.0))
    state = mpc.__getstate__()
    state.pop("_plain_constants")
    old = dmpc.CondensedMPC.__new__(dmpc.CondensedMPC)
    old.__setstate__(state)
    assert old._plain_constants is True
    agent = dmpc.Agent(0, mpc, [1.0, 2.0, 0.5, -0.5], solver="daqp")
    ref = np.array([0.5, 0.0, 0.0, 0.0])
    plan, info = old.decide(agent, ref)
    assert (
        info.success
        and plan.decision.tobytes() == mpc.decide(dmpc.Agent(0, mpc, agent.x, solver="daqp"), ref)[0].decision.tobytes()
    )


_vector_like = st.one_of(
    st.lists(_plant_values, min_size=0, max_size=5).map(lambda v: np.array(v, dtype=float)),
    st.lists(st.integers(-3, 3), min_size=1, max_size=4).map(np.array),  # integers: not float vectors
    st.lists(_plant_values, min_size=1, max_size=4).map(lambda v: np.array(v, dtype=np.float32)),
    st.lists(_plant_values, min_size=4, max_size=4).map(lambda v: np.array(v).reshape(2, 2)),  # a matrix
    st.sampled_from([np.array(1.0), 1.0, [1.0, 2.0], None]),  # a 0-d array, a number, a list, nothing
)


@settings(max_examples=300, deadline=None)
@given(values=st.lists(_vector_like, min_size=0, max_size=6), size=st.integers(0, 5))
def test_float_vectors_and_their_stack_are_the_per_entry_tests(values, size):
    """``float_vectors`` is the test of each entry (a float64 numpy array of one dimension) and ``stack_vectors``
    stacks exactly the lists of such vectors of one size, their bytes unchanged."""
    from dmpc.plants.base import float_vectors, stack_vectors

    each = [type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1 for v in values]
    assert float_vectors(values) is all(each)
    stacked = stack_vectors(values, size)
    if values and all(each) and all(v.shape == (size,) for v in values):
        assert stacked.shape == (len(values), size) and stacked.tobytes() == b"".join(v.tobytes() for v in values)
    else:
        assert stacked is None


@settings(max_examples=200, deadline=None)
@given(values=st.lists(_vector_like, min_size=1, max_size=5), data=st.data())
def test_checked_plant_states_pass_as_they_are_exactly_when_each_is_a_float_vector_of_its_size(values, data):
    from dmpc.errors import DimensionError
    from dmpc.plants.base import check_states

    sizes = [data.draw(st.sampled_from([len(v) if isinstance(v, np.ndarray) and v.ndim else 1, 0, 3]))
             for v in values]  # fmt: skip
    fit = all(type(v) is np.ndarray and v.dtype == np.float64 and v.shape == (n,) for v, n in zip(values, sizes))
    try:
        out = check_states("plant.step", values, sizes)
    except (DimensionError, TypeError, ValueError):
        assert not fit
        return
    assert (out is values) is fit
    assert all(o.dtype == np.float64 and o.shape == (n,) for o, n in zip(out, sizes))


def test_team_plant_arrays_pass_the_loops_vectors_as_they_are_and_word_the_rest():
    from dmpc.errors import DimensionError
    from dmpc.plants.base import team_step_arrays

    xs, us = [np.zeros(4), np.ones(4)], [np.zeros(2), np.ones(2)]
    x, u = team_step_arrays(xs, us, 2)
    assert all(a is b for a, b in zip(x + u, xs + us))
    stacked, _ = team_step_arrays(np.arange(8.0).reshape(2, 4), us, 2)  # a stack: its rows
    assert [r.tolist() for r in stacked] == [[0.0, 1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 7.0]]
    converted, _ = team_step_arrays([[1, 2], np.ones(2)], us, 2)  # a list of integers: converted
    assert converted[0].dtype == np.float64 and converted[0].tolist() == [1.0, 2.0]
    with pytest.raises(DimensionError, match=r"x\[0\] must be a vector"):
        team_step_arrays(np.zeros(2), us, 2)  # one vector where two were due: its entries are no vectors


def test_record_columns_of_float_vectors_are_their_bytes_and_of_the_rest_numpys_conversion():
    from dmpc.record import StepLog

    log = object.__new__(StepLog)
    rows = [np.array([1.0, -0.0]), np.array([np.nan, np.inf])]
    column = log._column(rows, 2)
    assert column.tobytes() == np.array(rows).tobytes() and not column.flags.writeable  # for reading only
    mixed = [np.array([1, 2]), np.array([3.0, 4.0])]  # integers: numpy's conversion, not their bytes
    assert log._column(mixed, 2).tolist() == [[1.0, 2.0], [3.0, 4.0]]


@settings(max_examples=100, deadline=None)
@given(rows=st.lists(st.lists(_plant_values, min_size=4, max_size=4), min_size=1, max_size=6),
       C=st.sampled_from(["select", "swap", "scaled", "state"]))  # fmt: skip
def test_output_by_rows_is_the_output_of_each_state_bit_for_bit(rows, C):
    """A controller that says ``output_by_rows`` gives, for stacked states, each state's own output bits."""
    mats = {"select": [[1.0, 0, 0, 0], [0, 1.0, 0, 0]], "swap": [[0, 1.0, 0, 0], [1.0, 0, 0, 0]],
            "scaled": [[2.0, 0, 0, 0], [0, 1.0, 0, 0]], "state": np.eye(4)}  # fmt: skip
    model = models.LinearModel(np.eye(4), np.ones((4, 1)), 0.1, np.array(mats[C], dtype=float))
    mpc = dmpc.CondensedMPC(model, Hp=3, Hu=1)
    assert mpc.output_by_rows is (C != "scaled")  # a scaling is a product: rounding may depend on the stack
    if mpc.output_by_rows:
        X = np.array(rows)
        with np.errstate(all="ignore"):
            assert [r.tobytes() for r in mpc.output(X)] == [mpc.output(x).tobytes() for x in X]


def test_team_range_check_on_states_of_another_size_is_each_agents_check():
    from dmpc.loop import _all_in_range

    agents = _scaled_team(1.0)[:2]
    for rows in (None, agents[0].controller):  # a state the controller cannot read: its own error, either way
        with pytest.raises(ValueError, match="mismatch"):
            _all_in_range(agents, [np.zeros(4), np.zeros(3)], True, rows)


def test_the_loop_computes_a_teams_selected_outputs_at_once_with_the_same_results():
    """A shared controller whose output picks states: the loop keeps each agent's row of one stacked output, and
    the run is the run of outputs computed agent by agent, bit for bit."""
    from dmpc.agent import Agent

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=5, Hu=2, u_bounds=(-1.0, 1.0))
    assert mpc.output_by_rows
    x0 = np.random.default_rng(2).uniform(-2, 2, (6, 4))
    calls = []
    original = Agent.output_of

    def counted(self, x):
        calls.append(self.id)
        return original(self, x)

    kept = dmpc.simulate(
        mpc, dmpc.graphs.ring(6), x0, 12, options=dmpc.TeamOptions(solver="daqp"), engine="agents", progress=False
    )
    Agent.output_of = counted
    try:
        assert kept.meta["engine"] == "agents"
        with pytest.MonkeyPatch.context() as mp:  # the loop told the controller's output is not by rows
            mp.setattr(type(mpc), "output_by_rows", property(lambda self: False))
            each = dmpc.simulate(
                mpc,
                dmpc.graphs.ring(6),
                x0,
                12,
                options=dmpc.TeamOptions(solver="daqp"),
                engine="agents",
                progress=False,
            )
    finally:
        Agent.output_of = original
    assert calls  # the run without the shared rows computed each agent's output
    for name in ("x", "y", "u", "du"):
        assert getattr(kept, name).tobytes() == getattr(each, name).tobytes()


def test_a_transport_that_keeps_no_statistics_is_not_asked_and_one_without_the_attribute_is():
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.transports import InProcessBus

    assert InProcessBus(None).records_stats is False
    assert InProcessBus(dmpc.Channel(stats=True)).records_stats is True
    assert InProcessBus(dmpc.Channel(loss=0.1, seed=1)).records_stats is False

    class Counted:  # a transport of its own: the bus's messages, its statistics counted, no records_stats
        def __init__(self, bus):
            self.bus, self.asked = bus, 0
            self.publish, self.collect, self.describe = bus.publish, bus.collect, bus.describe

        def stats(self, receiver):
            self.asked += 1
            return self.bus.stats(receiver)

    class CountedBus(InProcessBus):  # the bus itself, its statistics counted
        asked = 0

        def stats(self, receiver):
            CountedBus.asked += 1
            return super().stats(receiver)

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2)
    runs = {}
    for name, transport in (("own", Counted(InProcessBus(None))), ("bus", CountedBus(None)),
                            ("stats", CountedBus(dmpc.Channel(stats=True)))):  # fmt: skip
        CountedBus.asked = 0
        run = prepare_run(mpc, dmpc.graphs.ring(3), np.zeros((3, 4)), 2, dmpc.options.TeamOptions(solver="daqp"))
        scheduler = Scheduler(run.team, transport)
        scheduler.run(2, progress=False)
        runs[name] = (getattr(transport, "asked", 0) or CountedBus.asked, scheduler.record.arrays())
    assert runs["own"][0] == 6 and runs["bus"][0] == 0 and runs["stats"][0] == 6  # 3 agents, 2 steps
    assert runs["own"][1]["extras"] == runs["bus"][1]["extras"] == {}
    assert set(runs["stats"][1]["extras"]) >= {"age_steps", "fresh"}


def test_a_solved_solution_made_without_its_check_is_the_checked_one():
    from solvers.base import SOLVED, Solution, solved_solution

    z, y, extras = np.array([1.0, -2.0]), np.array([0.0, 0.5, -0.5]), {"daqp_exitflag": 1, "wall_time": 1e-5}
    fast, checked = solved_solution(z, y, 3, 2e-6, extras), Solution(z, y, SOLVED, 3, 2e-6, True, extras)
    assert type(fast) is Solution
    for f in dataclasses.fields(Solution):  # the same objects in every field (arrays compared by identity)
        assert getattr(fast, f.name) is getattr(checked, f.name) or getattr(fast, f.name) == getattr(checked, f.name)


def _spelled_out_sources(agent, nbrs, team, avoid_row):
    """What an inbox collects, spelled out from the definition: the in-neighbours (and the robots avoided, sorted,
    with collision avoidance), then the leader when the agent is pinned; what it avoids."""
    pinned = agent.pinning > 0.0 and team.leader is not None
    if not getattr(agent.controller, "avoids_collisions", False):
        return list(nbrs) + ([-1] if pinned else []), None, pinned
    avoid = list(nbrs) if avoid_row is None else avoid_row
    sources = sorted(set(nbrs) | set(avoid)) if avoid_row is not None else list(nbrs)
    if pinned:
        sources = [*sources, -1]
        if avoid_row is None:  # "communication": the avoided robots are the sources (the leader too)
            avoid = sources
    return sources, avoid, pinned


@pytest.mark.parametrize("collision_graph", [None, "all", "communication"])
@pytest.mark.parametrize("leader", [False, True])
def test_an_inbox_collects_what_its_definition_names_for_every_graph(collision_graph, leader):
    from dmpc.controllers.nmpc import UnicycleNMPC
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.transports import InProcessBus

    N = 4
    graphs = dmpc.graphs.periodic([dmpc.graphs.ring(N), dmpc.graphs.chain(N)], dwell=2)
    ctrl = UnicycleNMPC(T=0.1, Hp=4, collision_radius=0.3 if collision_graph else None)
    opts = dmpc.TeamOptions(collision_graph=collision_graph, leader=np.zeros(3) if leader else None,
                            pinning=[1.0, 0.0, 0.0, 0.5] if leader else None)  # fmt: skip
    run = prepare_run(ctrl, graphs, np.c_[np.arange(N), np.zeros(N), np.zeros(N)], 2, opts)
    s = Scheduler(run.team, InProcessBus(None, N=N))
    for g in range(run.team.topology.n_graphs):
        for agent, (idx, w) in zip(run.team.agents, run.team.topology.neighbors(g)):
            nbrs, weights, sources, avoid, pinned = s._neighbors[g][agent.id]
            row = None if s._avoid is None else s._avoid[agent.id]
            want = _spelled_out_sources(agent, idx.tolist(), run.team, row)
            assert (list(nbrs), list(weights)) == (idx.tolist(), w.tolist())
            assert (list(sources), None if avoid is None else list(avoid), pinned) == want


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_messages_not_decided_yet_are_decided_in_the_inbox_and_none_is_refused_for_it(noise):
    """A noisy channel hands each receiver a message of its own, not decided in range yet: the inbox decides it
    and, every number being in range, refuses nothing and records no refusal; a message out of range is
    refused and counted, decided or not."""
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.transports import InProcessBus

    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=4, Hu=2, u_bounds=(-1.0, 1.0))
    x0 = np.random.default_rng(4).uniform(-1, 1, (4, 4))
    res = dmpc.simulate(mpc, dmpc.graphs.ring(4), x0, 10, options=dmpc.TeamOptions(solver="daqp"),
                        channel=dmpc.Channel(0.0, 0, seed=3, noise=noise), engine="agents", progress=False)  # fmt: skip
    assert "refused_messages" not in res.extras
    run = prepare_run(mpc, dmpc.graphs.ring(4), x0, 1, dmpc.options.TeamOptions(solver="daqp"))
    s = Scheduler(run.team, InProcessBus(None, N=4))
    s.start()
    bad = StateMessage(2, 0, (np.nan, 0.0, 0.0, 0.0), output=(np.nan, 0.0))  # not decided yet, not in range
    s.transport.publish(bad)
    inbox = s.inbox(run.team.agents[3], 0, 0, 0.0)  # agent 3 hears agent 2 (the ring's in-neighbour)
    assert 2 not in inbox.neighbors and s._refused == {3: 1}
    s._refused.clear()
    assert set(s.inbox(run.team.agents[1], 0, 0, 0.0).neighbors) == {0}  # decided by the broadcast, in range
    assert s._refused == {}
