"""Every Python code block of README.md and docs/ runs as written (blocks of one file share a namespace)."""

from __future__ import annotations

import importlib.util
import os
import re
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def _blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text())


WITH_CODE = [p for p in FILES if _blocks(p)]
#: Optional extras a page's code needs: (text in the code, module) -> skipped without it.
NEEDS = (
    ("dmpc.runtime", "zenoh"),
    ("UnicycleNMPC", "casadi"),
    ("nmpc", "casadi"),
    ("MuJoCoPlant", "mujoco"),
    ("dmpc.ros2", "cyclonedds"),
    ("dmpc.ros2", "rosbags"),
    ("ZenohWire", "zenoh"),
)


@pytest.mark.slow
@pytest.mark.parametrize("path", WITH_CODE, ids=[str(p.relative_to(ROOT)) for p in WITH_CODE])
def test_python_blocks_run_as_written(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    code_text = "\n".join(_blocks(path))
    for marker, module in NEEDS:
        if marker in code_text and importlib.util.find_spec(module) is None:
            pytest.skip(f"{path.name} needs {module}, which is not installed")
    monkeypatch.chdir(tmp_path)  # blocks that save results write here, not into the repository
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict[str, object] = {"__name__": "__docs__"}
    for i, code in enumerate(_blocks(path)):
        try:
            with warnings.catch_warnings():
                # The docs use the current spelling: a deprecated keyword of dmpc's (options=) fails the block.
                warnings.filterwarnings("error", r".* is deprecated: pass (options|fleet)=", DeprecationWarning,
                                        module="__docs__")  # fmt: skip
                exec(compile(code, f"{path.name}, python block {i + 1}", "exec"), namespace)
        except Exception as exc:  # pragma: no cover - the failure message is the point
            pytest.fail(f"{path.relative_to(ROOT)}, python block {i + 1} fails: {type(exc).__name__}: {exc}")


def test_every_doc_with_code_is_collected() -> None:
    assert ROOT / "README.md" in WITH_CODE
    assert os.path.exists(ROOT / "docs")
