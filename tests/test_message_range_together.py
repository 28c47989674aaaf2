"""Messages decided together (``decide_in_range``: one sum of squares over all their predictions, the least,
greatest and sum of all their vectors): every message's verdict is still the one a number-by-number reading
gives, whatever the mix of good and bad messages, the order they are asked in, or a message that cannot be
decided with the others."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc.messages import StateMessage, decide_in_range, numbers_in_range
from dmpc.validation import MAX_MAGNITUDE

BAD = [math.nan, -math.nan, math.inf, -math.inf, 1.0000001 * MAX_MAGNITUDE, -2 * MAX_MAGNITUDE, 1e300]
EDGE = [MAX_MAGNITUDE, -MAX_MAGNITUDE, 0.99 * MAX_MAGNITUDE, 1e149, 5e-324, -0.0]


def _by_numbers(msg: StateMessage) -> bool:
    """The reference: every number read alone."""
    rows = [msg.state, msg.output or (), *(msg.plan or ()), *(msg.output_plan or ()), *msg.extras.values()]
    return all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE for row in rows for v in row)


def _make(rng: np.random.Generator, hp: int, bad: float | None, where: str) -> StateMessage:
    state, output = rng.normal(size=3), rng.normal(size=2)
    plan, out, est = rng.normal(size=(hp, 3)), rng.normal(size=(hp, 2)), rng.normal(size=2)
    if bad is not None:
        target = {"state": state, "output": output, "plan": plan, "output_plan": out, "extras": est}[where]
        target.reshape(-1)[rng.integers(target.size)] = bad
    return StateMessage.from_arrays(int(rng.integers(10)), 1, state, plan, 0.1, output=output, output_plan=out,
                                    kind="unicycle-nmpc", extras={"estimate": est})  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.integers(1, 8),
       st.lists(st.tuples(st.sampled_from(BAD + EDGE),
                          st.sampled_from(["state", "output", "plan", "output_plan", "extras"])), max_size=4))  # fmt: skip
def test_messages_decided_together_agree_with_reading_each_number(seed, count, hp, bad):
    rng = np.random.default_rng(seed)
    spoilt = dict(zip(rng.choice(count, size=min(len(bad), count), replace=False).tolist(), bad))
    msgs = [_make(rng, hp, *spoilt.get(i, (None, ""))) for i in range(count)]
    extra = StateMessage(0, 1, (0.0, math.nan))  # no predictions, made by hand: decided with the others
    decide_in_range([*msgs, extra])
    assert all(m._in_range in (None, _by_numbers(m)) for m in [*msgs, extra])  # decided rightly, or left alone
    assert not numbers_in_range(extra)
    for j in rng.permutation(count).tolist():
        assert numbers_in_range(msgs[j]) is _by_numbers(msgs[j])
    assert all(m._in_range is _by_numbers(m) for m in msgs)


def test_a_good_team_is_decided_by_one_call_and_a_bad_member_spoils_no_verdict():
    rng = np.random.default_rng(1)
    good = [_make(rng, 20, None, "") for _ in range(50)]
    decide_in_range(good)
    assert all(m._in_range is True for m in good)  # decided together
    mixed = [_make(rng, 20, None, "") for _ in range(20)] + [_make(rng, 20, math.nan, "output_plan")]
    mixed += [_make(rng, 20, -math.inf, "state"), _make(rng, 20, 0.99 * MAX_MAGNITUDE, "plan")]
    decide_in_range(mixed)
    assert [numbers_in_range(m) for m in mixed] == [True] * 20 + [False, False, True]


def test_a_team_of_states_alone_is_decided_together():
    rng = np.random.default_rng(5)
    team = [StateMessage.from_arrays(i, 3, rng.normal(size=4), output=rng.normal(size=2)) for i in range(30)]
    decide_in_range(team)
    assert all(m._in_range is True for m in team)
    bad = [StateMessage.from_arrays(i, 3, rng.normal(size=4), output=rng.normal(size=2)) for i in range(5)]
    bad[3] = StateMessage.from_arrays(3, 3, np.array([0.0, 1.0, math.nan, 0.0]))
    decide_in_range(bad)
    assert [m._in_range for m in bad] == [True, True, True, False, True]


def test_bad_vectors_with_good_predictions_are_refused_when_decided_together():
    rng = np.random.default_rng(2)
    msgs = [_make(rng, 5, None, "") for _ in range(5)] + [_make(rng, 5, math.nan, "extras")]
    msgs.append(_make(rng, 5, 2 * MAX_MAGNITUDE, "output"))
    decide_in_range(msgs)
    assert msgs[5]._in_range is False and msgs[6]._in_range is False
    assert all(m._in_range is True for m in msgs[:5])
    assert not numbers_in_range(msgs[5]) and not numbers_in_range(msgs[6])


def test_a_message_decided_before_keeps_its_answer():
    rng = np.random.default_rng(6)
    first = _make(rng, 4, math.nan, "plan")
    assert not numbers_in_range(first)
    decide_in_range([first, _make(rng, 4, None, "")])
    assert first._in_range is False


@pytest.mark.parametrize("plan", [[[1.0, 2.0, 3.0]], np.array([[1, 2, 3]]), np.array([[math.nan, 0.0, 0.0]], "f4")])
def test_messages_whose_plans_were_converted_at_once_are_decided_alone(plan):
    msg = StateMessage.from_arrays(0, 0, np.zeros(3), plan)
    decide_in_range([msg])
    assert msg._in_range is None  # its predictions are tuples: left to the question
    assert numbers_in_range(msg) is _by_numbers(msg)


def test_messages_of_different_shapes_are_decided_together_rightly():
    rng = np.random.default_rng(4)
    msgs = [_make(rng, hp, None, "") for hp in (3, 5, 3, 8)]
    msgs.append(StateMessage.from_arrays(1, 1, np.zeros(2), rng.normal(size=(4, 2))))  # another state size, no output
    decide_in_range(msgs)
    assert all(m._in_range is True for m in msgs)
    msgs.append(_make(rng, 5, math.inf, "plan"))
    decide_in_range(msgs)
    assert [numbers_in_range(m) for m in msgs] == [True] * 5 + [False]
    assert [numbers_in_range(m) for m in msgs] == [_by_numbers(m) for m in msgs]
