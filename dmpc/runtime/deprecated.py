"""``python -m dmpc.runtime``: the old command line, kept for one release as an alias of ``dmpc fleet``.

``python -m dmpc.runtime fleet [...]`` is now ``dmpc fleet demo [...]`` (the same options), and
``python -m dmpc.runtime member CONFIG`` is ``dmpc fleet member CONFIG``; each prints a deprecation
note, then runs the new command.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from ..cli import main as cli_main

__all__ = ["RENAMED", "main"]

#: Old subcommand -> the ``dmpc`` words that replace it.
RENAMED = {"fleet": ("fleet", "demo"), "member": ("fleet", "member")}


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``python -m dmpc.runtime ...`` as the ``dmpc fleet`` command it became, after a deprecation note.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code of :func:`dmpc.cli.main` (2 for an unknown subcommand).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    new = RENAMED.get(args[0]) if args else None
    if new is None:
        print("python -m dmpc.runtime is deprecated; its commands are now `dmpc fleet demo [...]` (was `fleet`) "
              "and `dmpc fleet member CONFIG` (was `member`): see `dmpc fleet --help`", file=sys.stderr)  # fmt: skip
        return 0 if args and args[0] in ("-h", "--help") else 2
    print(f"python -m dmpc.runtime {args[0]} is deprecated: use `dmpc {' '.join(new)}` (the same options)",
          file=sys.stderr)  # fmt: skip
    return cli_main([*new, *args[1:]])
