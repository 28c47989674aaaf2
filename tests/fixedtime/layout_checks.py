"""Checks shared by the layout tests of the modules split by job (``unicycle.py``, ``bounded.py``)."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import dmpc.fixedtime as ft

PACKAGE = Path(ft.__file__).resolve().parent
#: Line limit of a part.
MAX_LINES = 400


def assert_small(part: str) -> None:
    """``dmpc/fixedtime/<part>.py`` has at most :data:`MAX_LINES` lines."""
    lines = (PACKAGE / f"{part}.py").read_text().count("\n")
    assert lines <= MAX_LINES, f"dmpc/fixedtime/{part}.py has {lines} lines (limit {MAX_LINES})"


def assert_same_object(old: str, name: str, home: str) -> None:
    """``dmpc.fixedtime.<old>.<name>`` is the object ``dmpc.fixedtime.<home>`` defines."""
    old_module = importlib.import_module(f"dmpc.fixedtime.{old}")
    new_module = importlib.import_module(f"dmpc.fixedtime.{home}")
    assert getattr(old_module, name) is getattr(new_module, name)


def assert_imports_without_warning(old: str, names: list[str]) -> None:
    """A fresh interpreter imports every name from ``dmpc.fixedtime.<old>`` with warnings as errors."""
    code = f"from dmpc.fixedtime.{old} import {', '.join(sorted(names))}"
    done = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
