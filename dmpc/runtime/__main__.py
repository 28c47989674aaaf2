"""``python -m dmpc.runtime``: see :func:`dmpc.runtime.launch.main`."""

from __future__ import annotations

import sys

from .launch import main

sys.exit(main())
