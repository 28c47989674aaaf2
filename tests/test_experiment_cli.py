"""The experiment scripts share one command line (:func:`dmpc.experiment_cli.experiment_parser`)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from dmpc.experiment_cli import experiment_parser

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "experiments").glob("*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_every_script_builds_its_parser_from_the_shared_one(script):
    tree = ast.parse(script.read_text())
    own = [
        n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "ArgumentParser"
    ]
    shared = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "experiment_parser"]
    assert own == [] and len(shared) == 1, f"{script.name}: its own ArgumentParser at lines {own}"


@pytest.mark.parametrize("script", SCRIPTS[:3], ids=lambda p: p.name)
def test_the_help_is_plain_text_with_the_shared_out_option(script):
    out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "--out OUT" in out.stdout and "``" not in out.stdout and ":func:" not in out.stdout


def test_the_shared_options_have_one_type_and_meaning(tmp_path):
    parser = experiment_parser("Title.\n\nMore.", out="results/x", quick="short", seed=3, progress=True, dpi=90)
    args = parser.parse_args(["--out", str(tmp_path), "--quick", "--no-progress"])
    assert args.out == tmp_path and isinstance(args.out, Path)
    assert (args.quick, args.seed, args.no_progress, args.dpi) == (True, 3, True, 90)
    assert parser.description == "Title."
    bare = experiment_parser(None, out="o").parse_args([])
    assert vars(bare) == {"out": Path("o")}
    with pytest.raises(SystemExit):
        experiment_parser(None, out="o").parse_args(["--seed", "1"])
