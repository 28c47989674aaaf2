"""The command line every experiment script shares (``experiments/*.py``): one spelling of the common options.

Each script builds its parser with :func:`experiment_parser` and adds its own options to it::

    parser = experiment_parser(__doc__, out="results/horizon_sweep", quick="small CI grid", seed=0, progress=True)
    parser.add_argument("--Hp", ...)

so ``--out`` (a directory, a :class:`~pathlib.Path`), ``--quick``, ``--seed``, ``--no-progress`` and
``--dpi`` mean the same thing, with the same types, in every script, and ``--help`` prints plain text.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["experiment_parser"]


def experiment_parser(doc: str | None, *, out: str | Path, out_help: str = "output directory",
                      quick: str | None = None, seed: int | None = None, seed_help: str = "random seed (recorded)",
                      progress: bool = False, dpi: int | None = None,
                      dpi_help: str = "resolution of the PNG figures") -> argparse.ArgumentParser:  # fmt: skip
    """Return a parser with the options the experiment scripts share.

    Parameters
    ----------
    doc : str or None
        The script's docstring: its first paragraph is the description.
    out : str or Path
        Default of ``--out``, the directory the script writes.
    out_help : str
        Help of ``--out``.
    quick : str, optional
        Help of ``--quick`` (what the reduced run does); no ``--quick`` option without it.
    seed : int, optional
        Default of ``--seed``; no ``--seed`` option without it.
    seed_help : str
    progress : bool
        Add ``--no-progress`` (hide the progress bars).
    dpi : int, optional
        Default of ``--dpi``; no ``--dpi`` option without it.
    dpi_help : str

    Returns
    -------
    argparse.ArgumentParser
    """
    description = (doc or "").strip().split("\n\n")[0]
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(out), help=f"{out_help} (default {out})")
    if quick is not None:
        parser.add_argument("--quick", action="store_true", help=quick)
    if seed is not None:
        parser.add_argument("--seed", type=int, default=seed, help=f"{seed_help} (default {seed})")
    if progress:
        parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    if dpi is not None:
        parser.add_argument("--dpi", type=int, default=dpi, help=f"{dpi_help} (default {dpi})")
    return parser
