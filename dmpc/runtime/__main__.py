"""``python -m dmpc.runtime``: the deprecated alias of ``dmpc fleet demo`` and ``dmpc fleet member``."""

from __future__ import annotations

import traceback

from .commands import fast_exit
from .deprecated import main

try:
    code = main()
except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
    code = exc.code if isinstance(exc.code, int) else 2
except KeyboardInterrupt:
    code = 130
except BaseException:  # printed as Python would, then the fast exit below
    traceback.print_exc()
    code = 1
fast_exit(code)  # every file is written and closed: skip the interpreter's teardown (seconds under load)
