"""Tests of the per-agent Python around the team RTI step: its plans, references, records and the plant's rows.

References, each formed independently of the code under test: the plans the :class:`NMPCPlan` constructor
makes (and the stacking of each plan's own inputs), ``NMPCReference(...)`` itself, ``numpy.concatenate`` of
the plant's vectors and one plant step per agent, and the tuples of each message (its arrays must hold
their numbers).  Equalities are of bytes, not to a tolerance.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

import dmpc
from dmpc import graphs

pytest.importorskip("casadi")
pytest.importorskip("daqp")

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc.team import NMPCPlan, NMPCReference, PlanBatch
from dmpc.controllers.nmpc.team_rti import _reference
from dmpc.plants.base import stack_vectors
from dmpc.plants.unicycle import UnicyclePlant
from dmpc.scenarios.nmpc_unicycle import line_circle_pose

pytestmark = pytest.mark.filterwarnings("ignore::dmpc.errors.NoSpanningTreeWarning")

KW = dict(T=0.1, dv_bounds=0.1, domega_bounds=0.4, method="rti")
SLOTS = ("ctrl", "x", "_inputs", "_parent", "_first", "_states", "_batch")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arrays hold the same bytes (dtype and shape included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _team(c: UnicycleNMPC, K: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (K, 3)), rng.uniform(-0.6, 0.6, (K, c.Hp, 2))


# ----------------------------------------------------------------------------- plans
def test_a_batch_member_is_the_plan_the_constructor_makes() -> None:
    c = UnicycleNMPC(Hp=6, **KW)
    xs, U = _team(c, 4, seed=1)
    first = U[:, 0].copy()
    first.setflags(write=False)
    xr, Ur, fr = list(xs), list(U), list(first)  # the same row objects for both
    mine, theirs = PlanBatch(), PlanBatch()
    made = [mine.plan(c, xr[i], Ur[i], fr[i]) for i in range(4)]
    want = []
    for i in range(4):
        p = NMPCPlan(c, xr[i], Ur[i], theirs)
        p._first = fr[i]
        want.append(p)
    assert mine.plans == made and theirs.plans == want  # members in the order made
    for p, q in zip(made, want):
        assert type(p) is NMPCPlan
        assert all(getattr(p, s) is getattr(q, s) for s in ("ctrl", "x", "_inputs", "_parent", "_first", "_states"))
        assert p._batch is mine and q._batch is theirs
        assert _same(p.first_input, q.inputs[0]) and not p.first_input.flags.writeable
    assert all(_same(p.states, q.states) for p, q in zip(made, want))  # one rollout per batch, the same bits
    for p, q in zip(made, want):  # after a copy and a pickle (no ctrl: the NLP does not pickle)
        p2 = copy.copy(p)
        assert all(getattr(p2, s) is getattr(p, s) for s in SLOTS)
        state = {s: getattr(p, s) for s in ("x", "_inputs", "_first", "_states")}
        back = pickle.loads(pickle.dumps(state))
        assert all(_same(back[k], getattr(q, k)) for k in state)


def test_a_shifted_plan_is_the_plan_the_constructor_makes_and_joins_the_successor() -> None:
    c = UnicycleNMPC(Hp=5, **KW)
    xs, U = _team(c, 3, seed=2)
    batch = PlanBatch()
    plans = [NMPCPlan(c, xs[i], U[i], batch) for i in range(3)]
    x1 = list(xs + 0.05)
    shifted = [p.shifted(x1[i], p.first_input) for i, p in enumerate(plans)]
    succ = batch.successor()
    assert succ.plans == shifted
    for i, s in enumerate(shifted):
        want = NMPCPlan(c, x1[i], None, PlanBatch())  # what the constructor sets, and the parent link
        want._parent = plans[i]
        assert all(getattr(s, k) is getattr(want, k) for k in ("ctrl", "x", "_inputs", "_parent", "_first", "_states"))
        assert s._batch is succ
    alone = NMPCPlan(c, xs[0], U[0]).shifted(x1[0], U[0, 0])
    assert alone._batch is None and alone._parent is not None
    assert _same(alone.inputs, np.concatenate((U[0, 1:], U[0, -1:])))


@pytest.mark.parametrize("case", ["rows", "copied_row", "permuted", "fewer", "no_source"])
def test_shifted_inputs_from_the_team_array_equal_the_stacked_plans_inputs(case: str) -> None:
    c = UnicycleNMPC(Hp=7, substeps=2, **KW)
    xs, U = _team(c, 5, seed=3)
    first = U[:, 0].copy()
    first.setflags(write=False)
    rows = list(U)
    batch = PlanBatch()
    if case != "no_source":
        batch.source = (rows, U)
    inputs = list(rows)
    if case == "copied_row":
        inputs[2] = U[2].copy()  # the same numbers, not the array's row: stacked as usual
    order = [4, 0, 3, 1, 2] if case == "permuted" else list(range(5))
    members = order[:3] if case == "fewer" else order
    plans = [batch.plan(c, xs[i], inputs[i], first[i]) for i in members]
    x1 = xs + 0.1
    shifted = [p.shifted(x1[i], p.first_input) for i, p in zip(members, plans)]
    # the reference: each plan alone, its own inputs shifted and rolled out (a batch of one, no source)
    want = []
    for i in members:
        q = NMPCPlan(c, xs[i], U[i].copy(), PlanBatch()).shifted(x1[i], U[i, 0])
        want.append((q.inputs, q.states))
    assert shifted[-1].states is not None  # one read fills the successor
    assert all(s._states is not None and s._parent is None for s in shifted)
    for s, (wi, ws) in zip(shifted, want):
        assert _same(s.inputs, wi) and _same(s.states, ws)


def test_the_team_steps_references_are_the_dataclass_built_as_usual() -> None:
    poses = np.arange(12.0).reshape(4, 3)
    got, want = _reference(poses, None), NMPCReference(poses)
    assert type(got) is NMPCReference and got == want
    assert got.poses is poses and got.obstacles is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.poses = None  # type: ignore[misc]
    back = pickle.loads(pickle.dumps(got))
    assert _same(back.poses, poses) and back.obstacles is None
    assert copy.copy(got).poses is poses


# ----------------------------------------------------------------------------- the team step in the loop
def _run(N: int, steps: int, strategy: str | None, hooks: list | None = None):
    ctrl = UnicycleNMPC(T=0.1, Hp=10, v_bounds=0.8, omega_bounds=2.0, dv_bounds=0.1, domega_bounds=0.4,
                        consistency=5.0, method="rti")  # fmt: skip
    offsets = np.array([(-0.8 * (i // 4), 0.8 * (i % 4 - 1.5)) for i in range(N)])
    rng = np.random.default_rng(N)
    x0 = np.column_stack([offsets - 0.5 + rng.uniform(-0.1, 0.1, (N, 2)), rng.uniform(-0.2, 0.2, N)])
    team = dmpc.TeamOptions(leader=line_circle_pose(40.0), pinning=np.ones(N), offsets=offsets)
    return dmpc.simulate(ctrl, graphs.ring(N), x0, steps, team, strategy=strategy, hooks=hooks or [], progress=False)


def test_the_team_steps_decisions_hold_what_each_member_solved() -> None:
    seen = []

    def hook(k, agent, decision):
        seen.append((k, agent.id, decision, agent.x.copy()))

    res = _run(6, 4, "batched", [hook])
    assert len(seen) == 24
    for k, i, d, x in seen:
        info = d.info.detail
        assert type(d.reference) is NMPCReference and d.reference.obstacles is None
        assert not d.fallback and d.info.success and d.info.status == info.status
        assert _same(d.plan.first_input, d.plan.inputs[0]) and not d.plan.first_input.flags.writeable
        assert _same(d.info.extras["reference"], d.reference.poses[0]) and d.info.extras["slack"] == 0.0
        assert _same(info.solution.U, d.plan.inputs) and _same(info.predicted, info.solution.X)
        assert info.predicted is not info.solution.X  # the record's own copy
        assert type(info.warm) is bool and info.warm == (k > 0)
        assert _same(d.plan.x, x) and _same(res.u[k, i], d.plan.inputs[0])


def test_the_messages_arrays_hold_their_tuples_and_the_plans_positions() -> None:
    from dmpc.loop import Scheduler

    sent = []
    broadcast = Scheduler._broadcast

    def spy(self, msgs):
        sent.extend(msgs)
        return broadcast(self, msgs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Scheduler, "_broadcast", spy)
    try:
        _run(5, 3, "batched")
    finally:
        mp.undo()
    mine = [m for m in sent if m.agent >= 0]
    assert len(mine) == 5 * 4
    for m in mine:
        assert m.kind == "unicycle-nmpc"
        plan, out = m.plan_array, m.output_plan_array
        assert _same(m.output_array, np.array(m.state)[:2])
        if m.step == 0:  # before the first decision: the pose alone
            assert plan is None and out is None and m.plan is None and m.output_plan is None
            continue
        assert _same(plan, np.array(m.plan)) and _same(out, np.array(m.output_plan))
        assert _same(out, plan[:, :2]) and _same(m.output_array, np.array(m.state)[:2])
        assert m.output == m.state[:2] and plan.shape == (10, 3)


def test_a_controller_says_its_output_is_not_its_state() -> None:
    c = UnicycleNMPC(Hp=4, **KW)
    assert c.output_is_state is False and type(c).output_is_state is False


def test_the_team_step_and_the_per_agent_path_agree_as_before() -> None:
    team, alone = _run(6, 5, "batched"), _run(6, 5, None)
    assert np.abs(team.x - alone.x).max() < 1e-8
    assert np.isfinite(team.x).all() and not team.fallback.any()


# ----------------------------------------------------------------------------- the plant's rows
def _vectors(rng: np.random.Generator, K: int, size: int) -> list[np.ndarray]:
    return list(rng.normal(size=(K, size)))


@pytest.mark.parametrize("layout", ["rows_of_one_array", "own_arrays", "read_only", "one_strided", "one_fortran"])
def test_stacking_the_vectors_equals_their_concatenation(layout: str) -> None:
    rng = np.random.default_rng(7)
    vs = _vectors(rng, 9, 3)
    if layout == "own_arrays":
        vs = [v.copy() for v in vs]
    elif layout == "read_only":
        for v in vs:
            v.setflags(write=False)
    elif layout == "one_strided":
        vs[4] = np.arange(9.0)[::3]
    elif layout == "one_fortran":
        vs[2] = np.asfortranarray(np.arange(3.0))
    got = stack_vectors(vs, 3)
    assert _same(got, np.concatenate(vs).reshape(9, 3))
    assert stack_vectors([*vs[:3], vs[3].astype(np.float32)], 3) is None
    assert stack_vectors([*vs[:3], np.zeros(2)], 3) is None
    assert stack_vectors([*vs[:3], np.zeros((3, 1))], 3) is None


@pytest.mark.parametrize("layout", ["rows_of_one_array", "own_arrays", "one_strided"])
def test_step_rows_has_the_bits_of_one_step_per_agent_for_any_layout(layout: str) -> None:
    rng = np.random.default_rng(8)
    K = 12
    X = np.column_stack([rng.uniform(-3, 3, (K, 2)), rng.uniform(-4, 4, K)])
    Ua = np.column_stack([rng.uniform(-1, 1, K), rng.uniform(-2, 2, K)])
    Ua[3, 1] = 0.0  # the straight-line limit
    xs, us = list(X), list(Ua)
    if layout == "own_arrays":
        xs, us = [x.copy() for x in xs], [u.copy() for u in us]
    elif layout == "one_strided":
        buf = np.zeros(6)
        buf[::2] = X[5]
        xs[5] = buf[::2]
    plant = UnicyclePlant()
    got = plant.step_rows(0.0, 0.1, xs, us)
    want = [plant.step(0.0, 0.1, x, u) for x, u in zip(xs, us)]
    assert len(got) == K and all(_same(g, w) for g, w in zip(got, want))
    again = plant.step_rows(0.1, 0.1, got, us)  # the rows it returned, stepped again
    assert all(_same(g, plant.step(0.1, 0.1, x, u)) for g, x, u in zip(again, got, us))


# ----------------------------------------------------------------------------- arrays the team step has at hand
def test_the_stacked_states_are_the_batchs_rollout_only_for_its_members_in_order() -> None:
    from dmpc.controllers.nmpc.team import stacked_states

    c = UnicycleNMPC(Hp=6, **KW)
    xs, U = _team(c, 4, seed=5)
    batch = PlanBatch()
    plans = [NMPCPlan(c, xs[i], U[i], batch) for i in range(4)]
    assert stacked_states(plans) is None  # not rolled out yet
    assert plans[1].states is not None  # one read rolls out the batch
    got = stacked_states(plans)
    assert got is not None and _same(got, np.array([p.states for p in plans]))
    assert all(p.states.base is got or p.states is got[i] or _same(p.states, got[i]) for i, p in enumerate(plans))
    assert stacked_states(plans[::-1]) is None and stacked_states(plans[:3]) is None
    assert stacked_states([]) is None and stacked_states([None]) is None
    assert stacked_states([NMPCPlan(c, xs[0], U[0])]) is None  # a plan without a batch
    late = PlanBatch()  # a batch filled in two rounds has no one rollout
    two = [NMPCPlan(c, xs[i], U[i], late) for i in range(2)]
    assert two[0].states is not None and stacked_states(two) is not None
    three = [*two, NMPCPlan(c, xs[2], U[2], late)]
    assert three[2].states is not None  # the second fill rolls out the late member alone
    assert stacked_states(three) is None and stacked_states(two) is None
    assert _same(stacked_states(three[2:]), three[2].states[None])


def test_the_warm_starts_from_the_last_calls_arrays_equal_those_stacked_from_each_solution() -> None:
    from dmpc.controllers.nmpc.team_rti import TeamRTI

    seen = {}

    def hook(k, agent, decision):
        seen.setdefault(k, []).append(agent)

    _run(5, 3, "batched", [hook])
    agents = seen[2]
    fl = TeamRTI(agents[0].controller)
    prev = [a.workspace.solution for a in agents]
    x = np.array([a.x for a in agents])
    slow = fl._shift(prev, x)  # no arrays at hand: each solution stacked
    fl._solutions = (list(prev), np.array([p.X for p in prev]), np.array([p.U for p in prev]))
    fast = fl._shift(prev, x)
    assert all(_same(a, b) for a, b in zip(slow, fast))
    fl._solutions = (list(prev)[::-1], None, None)  # not the solutions in order: stacked again
    assert all(_same(a, b) for a, b in zip(slow, fl._shift(prev, x)))
    copies = [dataclasses.replace(p) for p in prev]  # the same numbers, other objects
    fl._solutions = (list(prev), None, None)
    assert all(_same(a, b) for a, b in zip(slow, fl._shift(copies, x)))
