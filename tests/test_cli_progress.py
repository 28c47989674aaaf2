"""Progress on a pipe: ``dmpc run`` writes plain lines at a bounded rate when standard error is not a terminal."""

from __future__ import annotations

import io
import re

from tqdm import tqdm

from dmpc import cli, progress
from dmpc.progress import PipeLines


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_redraws_become_lines_at_most_one_per_interval():
    out, clock = io.StringIO(), Clock()
    lines = PipeLines(out, interval=2.0, clock=clock)
    for _ in tqdm(range(100), desc="simulate", file=lines, mininterval=0, leave=False):
        clock.t += 0.25  # 25 s of (simulated) work, a redraw every 0.25 s
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text
    rows = text.splitlines()
    assert 25.0 / 2.0 - 1 <= len(rows) <= 25.0 / 2.0 + 1 and len(rows) == lines.lines
    assert all(re.fullmatch(r"simulate: +\d+% \d+/100 \[.*\]", row) for row in rows), rows
    counts = [int(re.search(r"(\d+)/100", row).group(1)) for row in rows]
    assert counts == sorted(counts) and counts[-1] >= 90


def test_a_bar_left_on_screen_ends_with_its_last_state_and_text_passes_at_once():
    out, clock = io.StringIO(), Clock()
    lines = PipeLines(out, interval=60.0, clock=clock)
    lines.write("before\n")
    bar = tqdm(total=10, desc="runs", file=lines, mininterval=0, leave=True)
    for k in range(10):
        clock.t += 1.0
        bar.update()
        if k == 4:
            lines.write("a warning while the bar runs\n")
            assert out.getvalue().endswith("a warning while the bar runs\n")  # not held back
    bar.close()
    assert out.getvalue().splitlines() == ["before", "a warning while the bar runs", out.getvalue().splitlines()[-1]]
    assert re.fullmatch(r"runs: 100% 10/10 \[.*\]", out.getvalue().splitlines()[-1])


def test_a_short_run_writes_no_progress_line():
    out = io.StringIO()
    lines = PipeLines(out, interval=3600.0)
    for _ in tqdm(range(1000), file=lines, mininterval=0, leave=False):
        pass
    assert out.getvalue() == "" and lines.lines == 0


def test_dmpc_run_on_a_pipe_prints_progress_lines(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "PIPE_INTERVAL", 0.0)  # every redraw a line: the run is short
    code = cli.main(["run", "thesis-ch3-di", "--set", "steps=400", "--set", "Hp=[3]", "--set", "solver=daqp",
                     "--out", str(tmp_path / "a"), "--no-figures"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 0
    assert "\r" not in err
    assert re.search(r"^\S.*: +\d+% \d+/400 \[", err, re.MULTILINE), err
    code = cli.main(["run", "thesis-ch3-di", "--set", "steps=400", "--set", "Hp=[3]", "--set", "solver=daqp",
                     "--out", str(tmp_path / "b"), "--no-figures", "--no-progress"])  # fmt: skip
    assert code == 0 and "/400" not in capsys.readouterr().err
