"""Wrong inputs an unlucky user passes, and the check that a public call meets them with a named error."""

from __future__ import annotations

import contextlib
import signal
import warnings

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import dmpc
from dmpc.errors import DMPCError

__all__ = ["HANG_S", "WRONG", "clean"]

#: Seconds any one call may take before it counts as a hang (a loaded two-core machine).
HANG_S = 60

#: Wrong things an unlucky user passes: wrong types, wrong shapes, non-finite and huge numbers, empty inputs.
WRONG = st.one_of(
    st.none(),
    st.text(max_size=4),
    st.binary(max_size=3),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.integers(-(10**400), 10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e151, float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e-320]),
    st.complex_numbers(max_magnitude=10),
    st.just(object()),
    st.just(lambda *args: None),
    st.lists(st.floats(), max_size=4),
    st.lists(st.lists(st.integers(-3, 3), max_size=3), max_size=3),  # ragged nestings
    st.lists(st.text(max_size=2), min_size=1, max_size=3),
    hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.sets(st.integers(), max_size=2),
    st.tuples(st.integers(), st.integers(), st.integers()),
)


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _deadline(seconds: int):
    def alarm(*_):
        raise _Hang(f"the call took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def clean(call, *, allow_nonfinite: bool = False):
    """Run ``call``: a result, or a DMPCError that is a ValueError or TypeError; anything else fails the test."""
    with _deadline(HANG_S), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return call()
        except dmpc.NonFiniteError:
            if not allow_nonfinite:
                raise
            return None
        except dmpc.BudgetExceeded as exc:  # a small max_wall_s, honoured
            return exc
        except DMPCError as exc:
            assert isinstance(exc, (ValueError, TypeError)), f"{type(exc).__name__} is neither: {exc}"
            assert str(exc), "an error without a message"
            return exc
