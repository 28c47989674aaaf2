"""``solvers.kernel._plain_data``: the one-pass test of a batch's ``f``, ``A`` and bounds that skips the usual checks.

It must say "plain" exactly when none of the checks it stands for would refuse the data (an independent
statement of them in numpy below); where it does not, ``solve_batch`` refuses with the usual message.
"""

from __future__ import annotations

import numpy as np
import pytest

from solvers import kernel
from solvers.errors import QPError

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="needs numba")


def _accepted(f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """The checks of f, A and the bounds, restated: finite data of bounded magnitude, rows that admit a point."""
    big = kernel.MAX_MAGNITUDE
    for arr in (f, A):
        if not np.isfinite(arr).all() or (arr.size and np.abs(arr).max() > big):
            return False
    with np.errstate(invalid="ignore"):
        if not ((lo <= hi) & (lo < np.inf) & (hi > -np.inf)).all():
            return False
    return all(np.abs(a[np.isfinite(a)]).max(initial=0.0) <= big for a in (lo, hi))


def _batch(rng: np.random.Generator, N: int = 6, n: int = 4, m: int = 5):
    f = rng.standard_normal((N, n))
    A = rng.standard_normal((m, n))
    lo = -rng.random((N, m))
    hi = rng.random((N, m))
    lo[rng.random((N, m)) < 0.2] = -np.inf
    hi[rng.random((N, m)) < 0.2] = np.inf
    return f, A, lo, hi


_DEFECTS = ["none", "nan_f", "inf_f", "big_f", "nan_A", "inf_A", "big_A", "lo_gt_hi", "nan_lo", "nan_hi",
            "lo_inf", "hi_minus_inf", "big_lo", "big_hi", "max_f", "equality", "both_infinite"]  # fmt: skip


@pytest.mark.parametrize("defect", _DEFECTS)
def test_plain_data_is_the_usual_checks(defect: str) -> None:
    rng = np.random.default_rng(_DEFECTS.index(defect))
    for _ in range(10):
        f, A, lo, hi = _batch(rng)
        i, j = int(rng.integers(f.shape[0])), int(rng.integers(lo.shape[1]))
        if defect == "nan_f":
            f[i, 0] = np.nan
        elif defect == "inf_f":
            f[i, 1] = -np.inf
        elif defect == "big_f":
            f[i, 2] = 1e151
        elif defect == "max_f":
            f[i, 2] = -kernel.MAX_MAGNITUDE  # the largest magnitude allowed
        elif defect == "nan_A":
            A[j % A.shape[0], 0] = np.nan
        elif defect == "inf_A":
            A[0, 1] = np.inf
        elif defect == "big_A":
            A[1, 0] = -2e150
        elif defect == "lo_gt_hi":
            lo[i, j], hi[i, j] = 1.0, 0.5
        elif defect == "nan_lo":
            lo[i, j] = np.nan
        elif defect == "nan_hi":
            hi[i, j] = np.nan
        elif defect == "lo_inf":
            lo[i, j], hi[i, j] = np.inf, np.inf
        elif defect == "hi_minus_inf":
            lo[i, j], hi[i, j] = -np.inf, -np.inf
        elif defect == "big_lo":
            lo[i, j] = -1e151
        elif defect == "big_hi":
            hi[i, j] = 1e160
        elif defect == "equality":
            lo[i, j] = hi[i, j] = 0.25
        elif defect == "both_infinite":
            lo[i, j], hi[i, j] = -np.inf, np.inf
        got = kernel._plain_data(f.reshape(-1), A.reshape(-1), lo.reshape(-1), hi.reshape(-1), kernel.MAX_MAGNITUDE)
        assert got == _accepted(f, A, lo, hi), defect
        H = np.broadcast_to(np.eye(f.shape[1]), (f.shape[0], f.shape[1], f.shape[1])).copy()
        if got:
            assert kernel.solve_batch(H, f, A, lo, hi).z.shape == f.shape
        else:
            with pytest.raises(QPError, match=r"must|infinite equality|no number meets"):
                kernel.solve_batch(H, f, A, lo, hi)


def test_plain_data_takes_per_member_constraint_matrices() -> None:
    rng = np.random.default_rng(9)
    f, A, lo, hi = _batch(rng)
    A3 = np.stack([A] * f.shape[0])
    assert kernel._plain_data(f.reshape(-1), A3.reshape(-1), lo.reshape(-1), hi.reshape(-1), kernel.MAX_MAGNITUDE)
    A3[3, 2, 1] = np.nan
    assert not kernel._plain_data(f.reshape(-1), A3.reshape(-1), lo.reshape(-1), hi.reshape(-1), kernel.MAX_MAGNITUDE)
    H = np.broadcast_to(np.eye(f.shape[1]), (f.shape[0], f.shape[1], f.shape[1])).copy()
    with pytest.raises(QPError, match="A must be finite"):
        kernel.solve_batch(H, f, A3, lo, hi)
