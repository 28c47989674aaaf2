"""The team RTI step adds ``2 W_u`` to its Hessians along the nonzero diagonals only: the same numbers as the dense
sum (checked bit for bit against ``H + W`` for banded and dense ``W``, contiguous and strided stacks), and the
team's condensed Hessians are ``2 (G' W G + W_u)`` of each member, computed here independently."""

from __future__ import annotations

import numpy as np
import pytest

from dmpc.controllers.nmpc.controller import UnicycleNMPC
from dmpc.controllers.nmpc.team_rti import TeamRTI, _add_diagonals


def _diagonals(W: np.ndarray) -> list[tuple[int, np.ndarray]]:
    n = W.shape[0]
    return [(o, np.diagonal(W, o).copy()) for o in range(1 - n, n) if np.diagonal(W, o).any()]


@pytest.mark.parametrize("offsets", [(0,), (-2, 0, 2), (-1, 0, 1), (-5, 3), (0, 7, -7), (-9,), (9,)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_adding_the_diagonals_is_adding_the_matrix(offsets, seed):
    rng = np.random.default_rng(seed)
    n = 10
    W = np.zeros((n, n))
    for o in offsets:
        W += np.diag(rng.normal(size=n - abs(o)), o)
    H = rng.normal(size=(6, n, n))
    H[0, 0, 1] = -0.0 if W[0, 1] != 0.0 else H[0, 0, 1]  # a signed zero on a diagonal: 0 + w as the dense sum
    expected = H + W
    got = H.copy()
    _add_diagonals(got, _diagonals(W), W)
    assert got.tobytes() == expected.tobytes()


def test_a_dense_matrix_or_a_strided_stack_is_added_whole():
    rng = np.random.default_rng(3)
    W = rng.normal(size=(8, 8))
    H = rng.normal(size=(4, 8, 8))
    got = H.copy()
    _add_diagonals(got, None, W)
    assert got.tobytes() == (H + W).tobytes()
    band = np.diag(rng.normal(size=8)) + np.diag(rng.normal(size=6), 2)
    big = rng.normal(size=(8, 8, 8))
    view = big[::2]  # not contiguous: added whole, in place
    expected = view + band
    _add_diagonals(view, _diagonals(band), band)
    assert view.tobytes() == expected.tobytes() and big[::2].tobytes() == expected.tobytes()


@pytest.mark.parametrize("shooting", ["multiple", "single"])
def test_the_team_hessians_are_each_members_condensed_hessian(shooting):
    ctrl = UnicycleNMPC(T=0.1, Hp=6, dv_bounds=0.1, domega_bounds=0.4, consistency=2.0, method="rti",
                        shooting=shooting)  # fmt: skip
    team = TeamRTI(ctrl)
    assert team._Wu2_diagonals is not None  # the input weights are banded
    W = np.diag(team.rti._wd + team.cmask * 2.0)  # every member's state weights (one consistency weight)
    errors = []
    solve = team.solve_batch

    def spy(H, f, A, lo, hi, working=None):  # type: ignore[no-untyped-def]
        # the reference: 2 (G' W G + W_u) of each row, from the linearisation this call's QPs were built on
        ns = H.shape[0]
        G = team._mapped(ns)[3][:ns, : team.nU, :].transpose(0, 2, 1)  # (ns, 3 Hp, nU)
        expected = 2.0 * (G.transpose(0, 2, 1) @ W @ G + team.Wu)
        errors.append(np.abs(H - expected).max() / max(1.0, np.abs(expected).max()))
        assert (H == H.transpose(0, 2, 1)).all()
        return solve(H, f, A, lo, hi, working=working)

    team.solve_batch = spy
    rng = np.random.default_rng(4)
    N = 5
    x = np.column_stack([rng.uniform(-1, 1, (N, 2)), rng.uniform(-0.3, 0.3, N)])
    ref = np.stack([np.column_stack([x[i, 0] + 0.1 * np.arange(1, 7), np.full(6, x[i, 1]), np.zeros(6)])
                    for i in range(N)])  # fmt: skip
    out = team.solve(x, ref, consistency=np.full(N, 2.0), own_plan=ref[:, :, :2])
    assert out.success.all() and errors and max(errors) <= 1e-12
