"""The benchmark's recording warns the user of nothing they could act on."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dmpc.bench.team import NeighbourTopology, random_neighbours, record_team
from dmpc.errors import NoSpanningTreeWarning


def test_the_team_recording_keeps_its_own_graphs_warning_to_itself():
    # the graph record_team(100) draws (seed 0) has no spanning tree: built directly, it warns
    with pytest.warns(NoSpanningTreeWarning):
        NeighbourTopology(random_neighbours(100, np.random.default_rng(0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoSpanningTreeWarning)
        warnings.simplefilter("error", UserWarning)
        rec = record_team(100, 1)
    assert rec.name == "team-N100-Hp10-Hu5"
