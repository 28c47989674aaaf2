"""The per-agent floor benchmark (benchmarks/per_agent_floor.py) measures the library's step: its fused and bare
steps give the library's numbers bit for bit, and its check refuses a step that does not.

No counts are asserted beyond their order: the script measures, the benchmark report reports.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "per_agent_floor.py"


def _script():
    spec = importlib.util.spec_from_file_location("per_agent_floor_bench", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_fused_and_bare_steps_are_the_librarys_step_and_leave_the_agent_as_it_was():
    bench = _script()
    ctx = bench.build(12)
    agent = ctx["agent"]
    before = (agent.x.copy(), agent.u_prev.copy(), agent.plan)
    bench.check(ctx)  # raises when a number differs
    for step in (bench.fused_factory(ctx), bench.bare_factory(ctx), lambda: bench.library_step(ctx)):
        _, z, _, message = step()
        assert message.agent == agent.id and message.step == ctx["k"] + 1 and np.all(np.isfinite(z))
        assert np.array_equal(agent.x, before[0]) and np.array_equal(agent.u_prev, before[1])
        assert agent.plan is before[2]  # put back: the next call solves the same QP


def test_the_check_refuses_a_step_that_is_not_the_librarys(monkeypatch):
    bench = _script()
    ctx = bench.build(12)
    fused = bench.fused_factory(ctx)

    def off_by_one_ulp():
        ref, z, u, message = fused()
        return np.nextafter(ref, np.inf), z, u, message

    monkeypatch.setattr(bench, "fused_factory", lambda _: off_by_one_ulp)
    with pytest.raises(AssertionError, match="fused step's reference differs"):
        bench.check(ctx)


def test_the_parent_refuses_a_missing_valgrind_and_impossible_sizes(monkeypatch, capsys):
    bench = _script()
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(SystemExit):
        bench.main(["--N", "12"])
    assert "valgrind is not on the PATH" in capsys.readouterr().err
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/valgrind")
    with pytest.raises(SystemExit):
        bench.main(["--N", "3"])
    assert "--N must exceed 3" in capsys.readouterr().err


@pytest.mark.valgrind
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_the_counts_order_the_library_above_the_fused_and_the_fused_above_the_bare_step(tmp_path):
    bench = _script()
    meta = bench.main(["--N", "12", "--calls", "50", "--steps", "2", "--out", str(tmp_path)])
    per = {r["variant"]: r["instructions_per_agent_step"] for r in meta["rows"]}
    assert 1e4 < per["bare"] < per["fused"] < per["library"] < 1e8
    assert (tmp_path / "floor.csv").read_text().startswith("variant,N,calls")
    assert '"derived"' in (tmp_path / "floor.json").read_text()
