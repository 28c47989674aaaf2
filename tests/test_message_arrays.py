"""StateMessage keeps its numbers as arrays in process: the same numbers as its tuples, never shared writable,
never on the wire, never carried over by ``replace``; the loop's finiteness test of a message agrees with a
number-by-number reading of it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc.messages import StateMessage, numbers_in_range
from dmpc.validation import MAX_MAGNITUDE


def _message(plan_rows: int = 4) -> StateMessage:
    rng = np.random.default_rng(3)
    return StateMessage.from_arrays(2, 7, rng.normal(size=3), rng.normal(size=(plan_rows, 3)), 0.7,
                                    output=rng.normal(size=2), output_plan=rng.normal(size=(plan_rows, 2)),
                                    kind="linear-mpc", extras={"estimate": rng.normal(size=2)})  # fmt: skip


def test_arrays_are_the_tuples_numbers_and_fresh_copies():
    msg = _message()
    for arr, values in ((msg.state_array, msg.state), (msg.plan_array, msg.plan), (msg.output_array, msg.output),
                        (msg.output_plan_array, msg.output_plan)):  # fmt: skip
        assert arr.tobytes() == np.array(values, dtype=float).tobytes()
        arr[...] = 99.0  # a caller's own array: writing it changes nothing the next caller sees
    assert msg.state_array.tobytes() == np.array(msg.state, dtype=float).tobytes()
    assert msg.plan_array.tobytes() == np.array(msg.plan, dtype=float).tobytes()


def test_arrays_do_not_follow_the_senders_array_after_the_message_is_made():
    x, plan = np.array([1.0, 2.0, 3.0]), np.ones((2, 3))
    msg = StateMessage.from_arrays(0, 0, x, plan)
    x[0], plan[0, 0] = -5.0, -5.0
    assert msg.state_array.tolist() == [1.0, 2.0, 3.0] == list(msg.state)
    assert msg.plan_array.tolist() == [[1.0, 1.0, 1.0]] * 2


def test_wire_equality_and_replace_ignore_the_arrays():
    msg = _message()
    back = StateMessage.from_bytes(msg.to_bytes())
    assert back == msg and back._arrays is None
    assert back.plan_array.tobytes() == msg.plan_array.tobytes()
    moved = dataclasses.replace(msg, plan=((9.0, 9.0, 9.0),), output_plan=None)
    assert moved._arrays is None  # the old plan's array is not carried over
    assert moved.plan_array.tolist() == [[9.0, 9.0, 9.0]]
    assert moved.output_plan_array is None  # an output of its own, and no predicted outputs


def test_a_ragged_plan_raises_on_asking_for_its_array_every_time():
    msg = StateMessage(1, 0, (0.0, 0.0), plan=((1.0, 2.0), (3.0,)))
    for _ in range(2):
        with pytest.raises(ValueError):
            _ = msg.plan_array


def _by_numbers(msg: StateMessage) -> bool:
    """The reference: every number read alone."""
    rows = [msg.state, msg.output or (), *(msg.plan or ()), *(msg.output_plan or ()), *msg.extras.values()]
    return all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE for row in rows for v in row)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1.0000001 * MAX_MAGNITUDE, -2 * MAX_MAGNITUDE,
                                 MAX_MAGNITUDE, -MAX_MAGNITUDE, 0.9 * MAX_MAGNITUDE, 1e149, 0.0])  # fmt: skip
@pytest.mark.parametrize("where", ["plan", "output_plan"])
@pytest.mark.parametrize("made", ["arrays", "tuples"])
def test_finiteness_of_predictions_agrees_with_reading_each_number(bad, where, made):
    plan, output_plan = np.zeros((5, 3)), np.zeros((5, 2))
    (plan if where == "plan" else output_plan)[3, 1] = bad
    if made == "arrays":
        msg = StateMessage.from_arrays(0, 0, np.zeros(3), plan, output=np.zeros(2), output_plan=output_plan)
    else:
        msg = StateMessage.from_dict(StateMessage.from_arrays(0, 0, np.zeros(3), plan, output=np.zeros(2),
                                                              output_plan=output_plan).to_dict())  # fmt: skip
    assert numbers_in_range(msg) is _by_numbers(msg)


def test_finiteness_of_many_large_entries_in_range():
    big = np.full((20, 3), 0.99 * MAX_MAGNITUDE)  # the sum of squares overflows, every entry is in range
    msg = StateMessage.from_arrays(0, 0, np.zeros(3), big)
    assert numbers_in_range(msg) and _by_numbers(msg)


def test_finiteness_of_a_ragged_plan_reads_every_number():
    assert numbers_in_range(StateMessage(1, 0, (0.0, 0.0), plan=((1.0, 2.0), (3.0,))))
    assert not numbers_in_range(StateMessage(1, 0, (0.0, 0.0), plan=((1.0, 2.0), (math.nan,))))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1.0000001 * MAX_MAGNITUDE, -2 * MAX_MAGNITUDE,
                                 MAX_MAGNITUDE, -MAX_MAGNITUDE, 0.9 * MAX_MAGNITUDE, 0.0])  # fmt: skip
@pytest.mark.parametrize("where", ["state", "output", "extras"])
@pytest.mark.parametrize("at", [0, 1, 3])
def test_finiteness_of_vectors_agrees_with_reading_each_number(bad, where, at):
    # min and max meet a NaN at every position (first, middle, last): a NaN anywhere is refused
    row = [1.0, -2.0, 3.0, 0.5]
    row[at] = bad
    fields = {"state": (0.0,) * 4, "output": (0.0, 0.0), "extras": {}}
    fields["extras" if where == "extras" else where] = {"estimate": tuple(row)} if where == "extras" else tuple(row)
    msg = StateMessage(0, 0, fields["state"], output=fields["output"], extras=fields["extras"])
    assert numbers_in_range(msg) is _by_numbers(msg)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([MAX_MAGNITUDE, -MAX_MAGNITUDE, 1.0000001 * MAX_MAGNITUDE])),
                min_size=1, max_size=6))  # fmt: skip
def test_finiteness_of_any_state_agrees_with_reading_each_number(values):
    msg = StateMessage(0, 0, tuple(values), output=tuple(reversed(values)))
    assert numbers_in_range(msg) is _by_numbers(msg)


def test_finiteness_is_decided_once_per_message_and_again_for_a_changed_copy():
    msg = StateMessage(0, 0, (1.0, 2.0))
    assert numbers_in_range(msg) and msg._in_range is True
    bad = dataclasses.replace(msg, state=(1.0, math.nan))  # a new message: its own answer
    assert bad._in_range is None and not numbers_in_range(bad) and bad._in_range is False
    assert numbers_in_range(msg)
    assert StateMessage.from_bytes(bad.to_bytes())._in_range is None  # off the wire: decided on first use


def test_a_controller_claiming_output_by_rows_gives_each_rows_output():
    from dmpc.controllers.nmpc.controller import UnicycleNMPC

    ctrl = UnicycleNMPC(T=0.1, Hp=5, method="rti")
    assert ctrl.output_by_rows
    states = np.random.default_rng(0).normal(size=(5, 3))
    stacked = np.asarray(ctrl.output(states))
    assert stacked.tobytes() == np.array([ctrl.output(s) for s in states]).tobytes()


def test_an_agents_predicted_outputs_are_the_outputs_of_its_predicted_states():
    import dmpc

    ctrl = dmpc.controllers.nmpc.controller.UnicycleNMPC(T=0.1, Hp=6, method="rti")
    agent = dmpc.Agent(0, ctrl, [0.0, 0.0, 0.1])
    agent.plan = type("P", (), {"states": np.random.default_rng(1).normal(size=(6, 3))})()
    msg = agent.message(1, 0.1)
    assert msg.output_plan == tuple(tuple(row[:2]) for row in agent.plan.states.tolist())
