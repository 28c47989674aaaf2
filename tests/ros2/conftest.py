"""ROS 2 tests: loopback only, a random ROS domain per test, peers built without dmpc's message code.

Every test gets its own random ``ROS_DOMAIN_ID`` (1..200; members started as
processes inherit it), and Cyclone DDS is configured for loopback only
(``CYCLONEDDS_URI``, set before the first participant), so two runs on one
machine never meet.  Skipped without the ``ros2`` extra.
"""

import os
import random
import shutil
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from foreign import LOOPBACK_XML, foreign_types

ROOT = Path(__file__).resolve().parents[2]
CH5 = ROOT / "experiments" / "fleets" / "minilab-ros2.toml"

os.environ["CYCLONEDDS_URI"] = LOOPBACK_XML  # before any participant of this process


@pytest.fixture
def domain(monkeypatch):
    """A random ROS domain for this test (also in the environment of the processes it starts)."""
    d = random.SystemRandom().randint(1, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    return d


@pytest.fixture(scope="session")
def types():
    """IdlStruct classes built from rosbags' type store (not dmpc's)."""
    return foreign_types()


@pytest.fixture
def participant(domain):
    """A raw cyclonedds participant on the test's domain (for the foreign peers)."""
    from cyclonedds.domain import DomainParticipant

    dp = DomainParticipant(domain)
    yield dp
    dp.__del__()


def fleet_copy(tmp_path, source=CH5, **replace):
    """Copy a fleet file into ``tmp_path``, replacing ``key = value`` lines (``start_timeout=3.0``)."""
    text = source.read_text().splitlines()
    out = []
    for line in text:
        key = line.split("=")[0].strip()
        if key in replace and "=" in line:
            line = f"{key} = {replace.pop(key)!r}".replace("'", '"')
        out.append(line)
    assert not replace, f"keys not in {source.name}: {replace}"
    target = tmp_path / source.name
    target.write_text("\n".join(out) + "\n")
    return target


@pytest.fixture
def tmp_out(tmp_path):
    yield tmp_path
    shutil.rmtree(tmp_path, ignore_errors=True)
