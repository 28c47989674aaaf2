"""A matched-entities count survives cyclonedds's sizing race (an entity matching during the query)."""

from __future__ import annotations

import pytest

from dmpc.ros2.dds import _MATCH_RETRIES, _matched_count


class _RacingWriter:
    """cyclonedds's two calls: size the buffer by one, fill it by the next, which returns the count of now."""

    def __init__(self, counts: list[int]):
        self.counts = counts  # what each successive C call sees
        self.calls = 0

    def _c_count(self) -> int:
        n = self.counts[min(self.calls, len(self.counts) - 1)]
        self.calls += 1
        return n

    def get_matched_subscriptions(self) -> list[int]:  # the library's code path, without the C library
        size = self._c_count()
        buffer = [0] * size
        ret = self._c_count()
        return [buffer[i] for i in range(ret)]  # IndexError when ret > size


@pytest.mark.parametrize("counts", [[2, 2], [1, 3, 3, 3], [0, 1, 1, 2, 2, 2], [1, 2, 2, 3, 3, 4, 4, 4]])
def test_a_count_raced_by_new_matches_is_asked_again(counts):
    writer = _RacingWriter(counts)
    assert _matched_count(writer.get_matched_subscriptions) == counts[-1]


def test_a_query_that_never_settles_raises_after_its_retries():
    writer = _RacingWriter(list(range(1000)))  # a new match between every two calls
    with pytest.raises(IndexError):
        _matched_count(writer.get_matched_subscriptions)
    assert writer.calls == 2 * _MATCH_RETRIES
