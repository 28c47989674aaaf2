"""The benchmark of today's code against the code at an issue's filing (benchmarks/against_filing.py) runs.

Its quick mode runs this checkout as both trees: the files are written with one row per run, and the two trees'
states agree exactly (same code, same numbers, whatever the timing).  A tree that is not a dmpc source tree is
refused before anything runs, and so is a count without Valgrind; where Valgrind is installed, one tree counted
twice gives the same counts.  No times are asserted: the script measures, the benchmark
report reports.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "against_filing.py"


def _script():
    spec = importlib.util.spec_from_file_location("against_filing_bench", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_quick_run_of_one_tree_against_itself_writes_its_rows_and_finds_no_deviation(tmp_path):
    bench = _script()
    out = tmp_path / "out"
    meta = bench.main(
        ["--quick", "--pairs", "1", "--src", str(ROOT), str(ROOT), "--out", str(out), "--commits", "abc1234"]
    )
    with open(out / "against_filing.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    saved = json.loads((out / "against_filing.json").read_text())
    runs = [(r["workload"], r["label"], r["pair"]) for r in rows]
    assert runs == [("per-agent", "old", "0"), ("per-agent", "new", "0"), ("team-rti", "old", "0"),
                    ("team-rti", "new", "0")]  # fmt: skip
    assert [(r["workload"], r["label"]) for r in saved["rows"]] == [(w, lab) for w, lab, _ in runs]
    for r in saved["rows"]:
        assert r["steps_timed"] == r["steps"] - 2  # the first interval and the last step's end are not timed
        assert r["median_cpu_ms"] > 0 and r["finite"] and r["tree"] == str(ROOT)
        assert r["load_1min"] >= 0 and r["utc"].startswith("20")
    per_agent = [r for r in saved["rows"] if r["workload"] == "per-agent"]
    assert all(r["engine"] == "agents" for r in per_agent)  # this tree has the choice: the per-agent loop forced
    assert all(r["strategy"] == "Batched" for r in saved["rows"] if r["workload"] == "team-rti")
    for workload in ("per-agent", "team-rti"):
        summary = saved["summary"][workload]
        assert summary["max_state_deviation"] == 0.0 and summary["max_final_state_deviation"] == 0.0
        assert summary["max_deviation_between_repeats_of_one_tree"] == 0.0
        assert len(summary["ratios_new_over_old"]) == 1 and not summary["estimate_comparable"]
    assert saved["trees"]["old"]["path"] == saved["trees"]["new"]["path"] == str(ROOT)
    assert saved["trees"]["old"]["commit_given"] == "abc1234" and saved["trees"]["new"]["commit_given"] is None
    assert "numpy" in json.dumps(saved["versions"]) and meta["pairs"] == 1
    assert [len(s["cpu_ms"]) for s in saved["steps_cpu_ms"]] == [r["steps_timed"] for r in saved["rows"]]


@pytest.mark.parametrize("make", ["empty", "missing", "no-solvers"])
def test_a_directory_that_is_not_a_source_tree_is_refused(tmp_path, capsys, make):
    bench = _script()
    bad = tmp_path / "tree"
    if make != "missing":
        bad.mkdir()
    if make == "no-solvers":
        (bad / "dmpc").mkdir()
        (bad / "dmpc" / "__init__.py").write_text("")
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--src", str(bad), str(ROOT)])
    err = capsys.readouterr().err
    expected = "is not a directory" if make == "missing" else "is not a dmpc source tree"
    assert expected in err and str(bad) in err
    if make == "no-solvers":
        assert "no solvers package" in err
    elif make == "empty":
        assert "no dmpc and no solvers package" in err


def test_instructions_need_valgrind_and_the_per_agent_workload(monkeypatch, capsys):
    bench = _script()
    monkeypatch.setattr(bench.shutil, "which", lambda name: None)
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--src", str(ROOT), str(ROOT), "--instructions"])
    assert "--instructions needs valgrind on the PATH" in capsys.readouterr().err
    monkeypatch.setattr(bench.shutil, "which", lambda name: "/usr/bin/valgrind")
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--src", str(ROOT), str(ROOT), "--instructions", "--workloads", "team-rti"])
    assert "--instructions counts the per-agent workload" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--src", str(ROOT), str(ROOT), "--instructions", "--count-N", "2"])
    assert "--count-N >= 4" in capsys.readouterr().err


@pytest.mark.valgrind
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_one_tree_counted_twice_gives_the_same_instructions(tmp_path):
    # Valgrind counts a deterministic loop: the same tree as OLD and NEW gives the same totals but for the tens of
    # thousands of instructions of a process's start-up that vary from run to run (about 1e-5 of a total of
    # billions).  Over the quick mode's few agent-steps that variation is a visible share of the difference, so the
    # totals are compared, and the counts per agent-step only for their size.
    bench = _script()
    meta = bench.main(["--quick", "--pairs", "1", "--src", str(ROOT), str(ROOT), "--workloads", "per-agent",
                       "--instructions", "--out", str(tmp_path)])  # fmt: skip
    counts = meta["instructions"]
    old, new = counts["old"], counts["new"]
    for key in ("instructions_base", "instructions_with_steps"):
        assert old[key] > 1e8 and abs(new[key] - old[key]) < 1e-3 * old[key]
    assert old["instructions_with_steps"] > old["instructions_base"]
    assert 1e4 < old["per_agent_step"] < 1e7 and 1e4 < new["per_agent_step"] < 1e7
    assert counts["ratio_new_over_old"] == pytest.approx(new["per_agent_step"] / old["per_agent_step"])
    assert counts["estimate_new"][0] == pytest.approx(190.0 * counts["ratio_new_over_old"])
    with open(tmp_path / "instructions.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["label"] for r in rows] == ["old", "new"] and int(rows[0]["N"]) == bench.QUICK_COUNT[0]
    assert json.loads((tmp_path / "against_filing.json").read_text())["instructions"]["N"] == bench.QUICK_COUNT[0]
