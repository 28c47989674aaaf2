"""``studies.ran_on``: where a study ran, in words (no "2 processes worker(s)")."""

from __future__ import annotations

import pytest

from dmpc import studies


def _double(x: int) -> int:
    return 2 * x


@pytest.mark.parametrize("workers, said", [(1, "in this process"), (2, "on 2 worker processes")])
def test_what_run_reports_reads_as_words(workers, said):
    report: dict = {}
    assert studies.run(_double, range(4), workers=workers, progress=False, report=report) == [0, 2, 4, 6]
    assert studies.ran_on(report) == said


@pytest.mark.parametrize(
    "report, said",
    [({"backend": "dask", "address": "local", "workers": 1}, "on a local Dask cluster of 1 worker"),
     ({"backend": "dask", "address": "tcp://10.0.0.2:8786", "workers": 4, "resubmitted": 1},
      "on the Dask cluster at tcp://10.0.0.2:8786 (4 workers), 1 task resubmitted"),
     ({"backend": "processes", "workers": 3, "resubmitted": 2}, "on 3 worker processes, 2 tasks resubmitted")],
)  # fmt: skip
def test_dask_and_resubmissions_are_named(report, said):
    assert studies.ran_on(report) == said
