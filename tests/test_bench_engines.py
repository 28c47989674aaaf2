"""The engines benchmark (dmpc.bench.engines): what it runs, and its section of the benchmark report.

The timings themselves are the benchmark's (not tested here); these tests check that both arms run the
same team (their outputs agree), that the Monte Carlo arm compares equal runs, and that the report's
section and target rows are built from the committed data and spliced into a report once.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from dmpc.bench import engines
from dmpc.bench.engines_report import HEADING, section, write_report

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "benchmarks" / "engines"


def test_both_arms_run_the_same_team():
    arrays = engines.team_run(25, "arrays", 6)
    agents = engines.team_run(25, "agents", 6)
    assert len(arrays["cpu_s"]) == len(agents["wall_s"]) == 6
    np.testing.assert_allclose(arrays["y"], agents["y"], rtol=0, atol=1e-9)  # kernel and DAQP: the same optimum
    assert arrays["row"]["peak_rss_mb"] > 0 and arrays["row"]["fallback_share"] == 0.0
    assert engines.pinning(25).sum() == 3  # agents 0, 10 and 20 hear the leader


def test_the_monte_carlo_arm_compares_equal_runs():
    mc = engines.montecarlo(6, 15, rounds=2)
    kinds = [c["kind"] for c in mc["calls"]]
    assert kinds.count("batch") == 2 and sum(c["runs"] for c in mc["calls"] if c["kind"] == "separate") == 6
    assert mc["max_difference"]["separate"] < 1e-12 and mc["max_difference"]["separate-agents"] < 1e-9
    summary = engines.montecarlo_summary(mc, 6)
    assert summary["separate_cpu_ratio"] == summary["separate_cpu_s"] / summary["batch_cpu_s"]


def test_the_schedule_alternates_the_engines_at_every_size():
    order = engines.schedule({"arrays": (10, 20000), "agents": (10,)}, repeats=2)
    assert order == [(10, "arrays"), (10, "agents"), (10, "arrays"), (10, "agents"), (20000, "arrays")]


def test_the_report_section_from_the_committed_data(tmp_path):
    (heading, body), targets = section(DATA)
    assert heading == HEADING
    for N in (10, 1000, 10000, 100000):
        assert f"\n| {N} | " in body
    assert len(targets) == 7 and all(row.startswith("| ") and row.endswith(" |") for row in targets)
    assert sum(row.startswith('| per-agent loop (`engine="agents"`) with DAQP <= 60 us') for row in targets) == 1
    report = tmp_path / "README.md"
    shutil.copy(ROOT / "docs" / "benchmarks" / "README.md", report)
    shutil.copytree(DATA, tmp_path / "engines")
    for _ in range(2):  # a second write replaces the first: one section, one set of rows
        write_report(tmp_path / "engines", report)
    text = report.read_text()
    assert text.count(f"## {HEADING}") == 1 and text.index(f"## {HEADING}") < text.index("## Targets")
    assert all(text.count(row) == 1 for row in targets)
