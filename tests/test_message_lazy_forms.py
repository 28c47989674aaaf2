"""A StateMessage made from arrays forms the tuples of its predictions (``plan``, ``output_plan``) when they are
first read: every reader sees exactly the tuples an eager conversion gives (element by element, checked bit for
bit on NaN payloads, signed zeros, subnormals and infinities), whatever it reads first; equality, hashing, ``repr``,
``replace``, pickling, copies, the JSON and ROS 2 round trips are those of a message built from the tuples; the
range check of the loop still refuses a bad number anywhere in a plan, without forming the tuples."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc.messages import StateMessage, numbers_in_range, plan_arrays, predicted_states
from dmpc.validation import MAX_MAGNITUDE

SPECIAL = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-310, math.inf, -math.inf, math.nan,
           struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_DEAD_BEEF))[0], 1.7976931348623157e308,
           MAX_MAGNITUDE, -1.0000001 * MAX_MAGNITUDE, 0.1, -1.5]  # fmt: skip


def _bits(rows: object) -> list[list[int]]:
    """Every float of a tuple of tuples as its 64 bits (so -0.0, NaN payloads and subnormals are compared exactly)."""
    return [[struct.unpack("<Q", struct.pack("<d", v))[0] for v in row] for row in rows]  # type: ignore[attr-defined]


def _eager(rows: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """The reference conversion: each entry alone, as a Python float."""
    return tuple(tuple(float(rows[i, j]) for j in range(rows.shape[1])) for i in range(rows.shape[0]))


def _raw(msg: StateMessage, name: str) -> object:
    """The value the field's slot holds now (the descriptor's ``raw_slot``)."""
    return StateMessage.__dict__[name].raw_slot.__get__(msg)


def _pair(plan: np.ndarray, output_plan: np.ndarray) -> tuple[StateMessage, StateMessage]:
    """A message made from arrays, and the same message built from the reference tuples."""
    state, output = np.array([0.5, -1.0, 2.0]), np.array([0.5, -1.0])
    lazy = StateMessage.from_arrays(3, 9, state, plan, 0.9, output=output, output_plan=output_plan, kind="unicycle-nmpc",
                                    extras={"estimate": np.array([1.0, 2.0])})  # fmt: skip
    eager = StateMessage(3, 9, (0.5, -1.0, 2.0), _eager(plan), 0.9, (0.5, -1.0), _eager(output_plan),
                         "unicycle-nmpc", {"estimate": (1.0, 2.0)})  # fmt: skip
    return lazy, eager


_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True), st.sampled_from(SPECIAL))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.data(), st.sampled_from(["attribute", "eq", "repr", "dict", "bytes", "replace", "pickle"]))
def test_tuples_formed_on_read_are_the_eager_tuples_whatever_is_read_first(hp, data, first):
    plan = np.array(data.draw(st.lists(st.lists(_floats, min_size=3, max_size=3), min_size=hp, max_size=hp)))
    out = np.array(data.draw(st.lists(st.lists(_floats, min_size=2, max_size=2), min_size=hp, max_size=hp)))
    lazy, eager = _pair(plan, out)
    assert _raw(lazy, "plan") is not None and not isinstance(_raw(lazy, "plan"), tuple)  # not formed yet
    if first == "attribute":
        _ = lazy.plan
    elif first == "eq":
        # as two messages of these tuples compare: a NaN is unequal to every other NaN object
        assert (lazy == eager) is not (np.isnan(plan).any() or np.isnan(out).any())
    elif first == "repr":
        assert repr(lazy) == repr(eager)
    elif first == "dict":
        assert _bits(lazy.to_dict()["plan"]) == _bits(eager.to_dict()["plan"])
        assert _bits(lazy.to_dict()["output_plan"]) == _bits(eager.to_dict()["output_plan"])
    elif first == "bytes":
        assert lazy.to_bytes() == eager.to_bytes()
    elif first == "replace":
        moved = dataclasses.replace(lazy, step=10)
        assert _bits(moved.plan) == _bits(eager.plan) and _bits(moved.output_plan) == _bits(eager.output_plan)
    else:
        back = pickle.loads(pickle.dumps(lazy))
        assert _bits(back.plan) == _bits(eager.plan) and _bits(back.output_plan) == _bits(eager.output_plan)
    for name in ("plan", "output_plan"):
        got = getattr(lazy, name)
        assert type(got) is tuple and all(type(r) is tuple and all(type(v) is float for v in r) for r in got)
        assert _bits(got) == _bits(getattr(eager, name))
        assert getattr(lazy, name) is got  # formed once
    assert lazy.to_bytes() == eager.to_bytes()
    assert repr(lazy) == repr(eager)
    assert lazy.plan_array.tobytes() == plan.tobytes() and lazy.output_plan_array.tobytes() == out.tobytes()


def test_equal_messages_are_equal_before_and_after_the_tuples_are_formed():
    rng = np.random.default_rng(5)
    plan, out = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    a, eager = _pair(plan, out)
    b, _ = _pair(plan, out)
    assert a == b and a == eager and eager == a  # formed by the comparison
    c, _ = _pair(plan, out)
    public = slice(0, 9)  # the private caches (_arrays, _in_range) differ by construction, as before
    assert dataclasses.astuple(c)[public] == dataclasses.astuple(eager)[public]
    e, _ = _pair(plan, out)
    assert {k: v for k, v in dataclasses.asdict(e).items() if not k.startswith("_")} == \
        {k: v for k, v in dataclasses.asdict(eager).items() if not k.startswith("_")}  # fmt: skip
    d, _ = _pair(plan + 1.0, out)
    assert d != eager and d != a
    names = ["agent", "step", "state", "plan", "time", "output", "output_plan", "kind", "extras", "_arrays", "_in_range"]  # fmt: skip
    assert [f.name for f in dataclasses.fields(StateMessage)] == names
    with pytest.raises(TypeError, match="unhashable"):  # a dict field (extras): unhashable, as before
        hash(a)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.plan = None  # type: ignore[misc]


def test_copies_round_trips_and_replace_of_a_message_whose_tuples_are_not_formed():
    rng = np.random.default_rng(6)
    plan, out = rng.normal(size=(4, 3)), rng.normal(size=(4, 2))
    for make in (lambda m: copy.copy(m), lambda m: copy.deepcopy(m), lambda m: pickle.loads(pickle.dumps(m)),
                 lambda m: StateMessage.from_bytes(m.to_bytes()), lambda m: StateMessage.from_dict(m.to_dict())):  # fmt: skip
        lazy, eager = _pair(plan, out)
        other = make(lazy)
        assert other == eager and other.plan == _eager(plan) and other.output_plan == _eager(out)
    lazy, eager = _pair(plan, out)
    moved = dataclasses.replace(lazy, plan=((9.0, 9.0, 9.0),))
    assert moved.plan == ((9.0, 9.0, 9.0),) and moved.output_plan == _eager(out) and moved._arrays is None
    lazy, _ = _pair(plan, out)
    dropped = dataclasses.replace(lazy, plan=None, output_plan=None)
    assert dropped.plan is None and dropped.output_plan is None and dropped.plan_array is None


def test_tuples_formed_late_hold_the_numbers_of_when_the_message_was_made():
    plan, out = np.ones((3, 3)), np.ones((3, 2))
    lazy = StateMessage.from_arrays(0, 0, np.zeros(3), plan, output=np.zeros(2), output_plan=out)
    plan[...] = math.nan
    out[...] = -7.0
    assert lazy.plan == ((1.0, 1.0, 1.0),) * 3 and lazy.output_plan == ((1.0, 1.0),) * 3
    assert numbers_in_range(lazy)


@pytest.mark.parametrize("plan", [[[1.0, 2.0, 3.0]], np.array([[1, 2, 3]]), np.array([[1.0, 2.0, 3.0]], np.float32),
                                  np.array([[1.0, 2.0, 3.0]])[:, ::-1], np.zeros((0, 3))])  # fmt: skip
def test_any_plan_form_gives_the_tuples_of_its_numbers(plan):
    msg = StateMessage.from_arrays(0, 0, np.zeros(3), plan)
    expected = tuple(tuple(float(v) for v in row) for row in np.asarray(plan, dtype=float))
    assert msg.plan == expected and msg.output_plan is None
    assert msg.plan_array.tobytes() == np.asarray(plan, dtype=float).tobytes()
    assert predicted_states(msg).tobytes() == np.asarray(plan, dtype=float).tobytes()


def test_a_subclass_gets_its_tuples_at_once():
    class Tagged(StateMessage):
        __slots__ = ()

    msg = Tagged.from_arrays(0, 0, np.zeros(3), np.ones((2, 3)), output=np.zeros(2), output_plan=np.ones((2, 2)))
    assert type(msg) is Tagged and _raw(msg, "plan") == ((1.0, 1.0, 1.0),) * 2
    assert _raw(msg, "output_plan") == ((1.0, 1.0),) * 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1.0000001 * MAX_MAGNITUDE, -1e300])
@pytest.mark.parametrize("where", ["plan", "output_plan"])
@pytest.mark.parametrize("at", [(0, 0), (2, 1), (4, -1)])
def test_a_bad_number_anywhere_in_a_plan_is_refused_without_forming_the_tuples(bad, where, at):
    plan, out = np.zeros((5, 3)), np.zeros((5, 2))
    (plan if where == "plan" else out)[at] = bad
    msg = StateMessage.from_arrays(0, 0, np.zeros(3), plan, output=np.zeros(2), output_plan=out)
    assert not numbers_in_range(msg)
    assert not isinstance(_raw(msg, "plan"), tuple) and not isinstance(_raw(msg, "output_plan"), tuple)
    assert [a.tobytes() for a in plan_arrays(msg)] == [plan.tobytes(), out.tobytes()]
    # the reference: the formed tuples, every number read alone
    assert not all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE for r in (*msg.plan, *msg.output_plan) for v in r)


def test_receivers_in_process_read_the_arrays_without_forming_the_tuples():
    import dmpc
    from dmpc.controllers.nmpc.controller import UnicycleNMPC

    ctrl = UnicycleNMPC(T=0.1, Hp=5, dv_bounds=0.1, domega_bounds=0.4, method="rti")
    N = 4
    seen: list[StateMessage] = []

    class Spy(dmpc.strategies.Batched):
        def decide(self, agents, inboxes):  # type: ignore[no-untyped-def]
            seen.extend(m for inbox in inboxes for _, m in inbox.neighbors.values())
            return super().decide(agents, inboxes)

    x0 = np.column_stack([np.zeros(N), np.arange(N, dtype=float), np.zeros(N)])
    team = dmpc.TeamOptions(leader=lambda t: np.array([0.3 * t, 0.0, 0.0]), pinning=np.ones(N))
    res = dmpc.simulate(ctrl, dmpc.graphs.ring(N), x0, 4, team, strategy=Spy(), progress=False)
    planned = [m for m in seen if m.step > 0]
    assert planned and all(not isinstance(_raw(m, "plan"), tuple) for m in planned)
    assert all(m.plan is not None and len(m.plan) == 5 for m in planned)  # and formed when asked
    assert np.isfinite(np.asarray(res.x)).all()


@settings(max_examples=60, deadline=None)
@given(hp=st.integers(0, 6), with_output=st.booleans(), eager=st.booleans(), read=st.booleans())
def test_output_plan_length_is_the_rows_of_the_output_plan_without_forming_it(hp, with_output, eager, read):
    """``output_plan_length`` is ``len(output_plan_array)`` (0 without one), for tuples, arrays not yet formed
    into tuples and arrays already formed, and reading it forms nothing."""
    states = np.arange(hp * 3, dtype=float).reshape(hp, 3) if hp else None
    outputs = None if states is None or not with_output else states[:, :2] * 0.5
    out = np.array([1.0, 2.0]) if with_output else None
    if eager:
        msg = StateMessage(4, 1, (1.0, 2.0, 3.0), None if states is None else tuple(map(tuple, states.tolist())), 0.0,
                           None if out is None else tuple(out.tolist()),
                           None if outputs is None else tuple(map(tuple, outputs.tolist())))  # fmt: skip
    else:
        msg = StateMessage.from_arrays(4, 1, np.array([1.0, 2.0, 3.0]), states, 0.0, output=out, output_plan=outputs)
    if read:
        _ = msg.output_plan, msg.plan  # the tuples formed
    length = msg.output_plan_length
    if not eager and not read and hp:  # nothing formed by reading the length
        for name in ("plan", "output_plan") if with_output else ("plan",):
            assert repr(StateMessage.__dict__[name].raw_slot.__get__(msg)) == "<formed on read>"
    arr = msg.output_plan_array
    assert length == (0 if arr is None else len(arr))
