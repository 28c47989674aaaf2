"""Every ``--help`` of the command line is plain text: no reStructuredText roles, literals or directives."""

from __future__ import annotations

import argparse
import re

import pytest

from dmpc import cli
from dmpc.bench.__main__ import parser as dmpc_bench_parser
from solvers.bench.__main__ import parser as solvers_bench_parser

#: reST a terminal would show raw: roles (``:func:`x```), inline literals (double backquotes), ``::`` blocks.
MARKUP = re.compile(r":(func|class|mod|meth|attr|data|ref|doc):`|``|::\s*$", re.MULTILINE)


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))


def _all_parsers():
    yield from _walk(cli._parser(), ("dmpc",))
    yield ("dmpc", "bench"), dmpc_bench_parser()
    yield ("python -m solvers.bench",), solvers_bench_parser()


@pytest.mark.parametrize("path,parser", list(_all_parsers()), ids=lambda v: " ".join(v) if isinstance(v, tuple) else "")
def test_help_is_plain_text(path, parser):
    text = parser.format_help()
    found = sorted({m.group(0).strip() for m in MARKUP.finditer(text)})
    assert not found, f"{' '.join(path)} --help shows markup {found}:\n{text}"


def test_the_checker_sees_markup():
    bad = argparse.ArgumentParser(description="see :func:`dmpc.simulate` and ``x``::\n\n    code",
                                  formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    assert {m.group(0).strip() for m in MARKUP.finditer(bad.format_help())} == {":func:`", "``", "::"}


def test_every_command_is_reached():
    names = {" ".join(p) for p, _ in _all_parsers()}
    for expected in ("dmpc run", "dmpc fleet up", "dmpc fleet demo", "dmpc fleet member", "dmpc agent", "dmpc bench"):
        assert expected in names


def test_the_two_benchmark_commands_name_each_other():
    assert "python -m solvers.bench" in dmpc_bench_parser().format_help()
    assert "dmpc bench" in solvers_bench_parser().format_help()
