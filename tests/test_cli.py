from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest

import dmpc
from dmpc.cli import main, parse_override


def test_list_shows_names_descriptions_references(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("thesis-ch3-si", "thesis-ch3-compare", "thesis-ch3-di", "leader-follower-di"):
        assert name in out
    assert "Fig. 3.2" in out and "Figs. 3.3-3.4" in out


def test_run_writes_results_figures_and_summary(tmp_path, capsys):
    out = tmp_path / "di"
    code = main(["run", "thesis-ch3-di", "--out", str(out), "--set", "steps=40", "--set", "Hp=[3,9]"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "tol" in printed and "Hp=3" in printed and "Hp=9" in printed
    for label in ("Hp=3", "Hp=9"):
        assert (out / label / "meta.json").exists() and (out / label / "x.csv").exists()
        back = dmpc.load(out / label)
        assert back.x.shape == (41, 4, 2)
    assert not (out / "Hp=6").exists()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["fig3_5.png", "fig3_6.png"]
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["label"] for r in rows] == ["Hp=3", "Hp=9"]
    for row in rows:
        assert math.isclose(float(row["tol"]), 0.12)
        t = float(row["consensus_time_s"])  # "inf" parses too
        assert t > 0
        assert float(row["input_energy"]) > 0 and float(row["peak_abs_u"]) > 0


def test_run_no_figures_and_default_dir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "thesis-ch3-compare", "--set", "steps=10", "--no-figures"]) == 0
    out = tmp_path / "results" / "thesis-ch3-compare"
    assert (out / "summary.csv").exists() and (out / "delta-u" / "meta.json").exists()
    assert not list(out.glob("*.png"))
    meta = json.loads((out / "positional" / "meta.json").read_text())
    assert meta["meta"]["controller"]["form"] == "positional"


def test_unknown_scenario_exits_2_listing_known(capsys):
    assert main(["run", "no-such-scenario"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'no-such-scenario'" in err
    assert "thesis-ch3-si" in err and "thesis-ch3-compare" in err


def test_bad_override_and_bad_usage_exit_2(tmp_path, capsys):
    assert main(["run", "thesis-ch3-si", "--out", str(tmp_path), "--set", "nonsense=1"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert main(["run", "thesis-ch3-si", "--set", "noequals"]) == 2
    assert main([]) == 2
    assert main(["frobnicate"]) == 2


def test_parse_override_literals():
    assert parse_override("steps=100") == ("steps", 100)
    assert parse_override("Hp=[3, 6]") == ("Hp", [3, 6])
    assert parse_override("Q=2.5") == ("Q", 2.5)
    assert parse_override("solver=daqp") == ("solver", "daqp")
    assert parse_override("tol=None") == ("tol", None)
    assert parse_override("progress=false") == ("progress", False)


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    assert "list" in capsys.readouterr().out
    assert main(["run", "--help"]) == 0
    assert "--set" in capsys.readouterr().out


def test_bench_forwards_or_explains(capsys, monkeypatch):
    import types

    seen = {}
    fake = types.ModuleType("solvers.bench")
    fake.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(sys.modules, "solvers.bench", fake)
    assert main(["bench", "--quick", "--x", "1"]) == 0
    assert seen["argv"] == ["--quick", "--x", "1"]


@pytest.mark.slow
def test_module_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "dmpc.cli", "list"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "thesis-ch3-di" in proc.stdout


def test_run_parquet_round_trips(tmp_path):
    pytest.importorskip("pyarrow")
    out = tmp_path / "pq"
    assert (
        main(["run", "thesis-ch3-si", "--out", str(out), "--set", "steps=12", "--format", "parquet", "--no-figures"])
        == 0
    )
    assert (out / "Hp=3" / "x.parquet").exists()
    assert dmpc.load(out / "Hp=3").x.shape == (13, 4, 1)


def test_scenario_without_composite_figures_gets_one_plot_per_result(tmp_path, monkeypatch):
    from dmpc import graphs, models
    from dmpc.scenarios import registry

    def run(steps=5, **_):
        mpc = dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=1)
        x0 = [[1.0], [2.0], [3.0], [4.0]]
        return {
            "only run": dmpc.simulate(mpc, graphs.periodic(graphs.thesis_ch3_switching()), x0, steps, progress=False)
        }

    monkeypatch.setitem(registry._REGISTRY, "tmp-plain", registry.Scenario("tmp-plain", "plain", run))
    out = tmp_path / "plain"
    assert main(["run", "tmp-plain", "--out", str(out), "--set", "steps=8"]) == 0
    assert (out / "only_run" / "meta.json").exists()
    assert [p.name for p in out.glob("*.png")] == ["only_run.png"]
