"""The ``solver_options`` of :class:`~dmpc.controllers.nmpc.UnicycleNMPC`, checked before anything is built.

Three kinds of keys:

- ``"dmpc.<name>"``: dmpc's own options (:data:`DMPC_OPTIONS`: the RTI tolerances, budget and fallback,
  the consistency tolerance of every plan);
- CasADi ``nlpsol`` options (``"print_time"``, ``"expand"``, ...), passed to ``nlpsol``;
- IPOPT options, as ``"ipopt.<name>"`` or plain ``"<name>"``.

Every key and value is checked against what the solver accepts (IPOPT's own option registry, read
once per machine from IPOPT's option documentation and cached; CasADi's option table for ``nlpsol``)
before the first step: an unknown name gets a did-you-mean error, a value of the wrong type, out of
range or not among the allowed settings an error naming the option and what it takes
(:class:`~dmpc.errors.ParameterError`); never a raw CasADi or IPOPT error at the first solve.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import numbers
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ParameterError
from .sqp import DEFECT_TOL, FALLBACK, FALLBACKS, MAX_ITER, STEP_TOL

__all__ = ["DMPC_OPTIONS", "IpoptOption", "check_solver_options", "dmpc_options", "ipopt_registry"]

#: dmpc's own options (key without the ``"dmpc."`` prefix -> (default, what it takes)).
DMPC_OPTIONS: dict[str, tuple[Any, str]] = {
    "step_tol": (STEP_TOL, "a number > 0: largest inf-norm of the last RTI input step of a solved plan (m/s, rad/s)"),
    "defect_tol": (DEFECT_TOL, "a number > 0: largest gap between a plan's states and the rollout of its inputs "
                               "(m, rad), RTI and IPOPT"),
    "max_iter": (MAX_ITER, "an integer >= 1: Gauss-Newton QPs per RTI solve"),
    "fallback": (FALLBACK, "'ipopt' or 'none': what an RTI solve that is not solved turns to"),
}  # fmt: skip


def dmpc_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """Return dmpc's own options (``"dmpc.*"`` keys of ``options``, validated) with the defaults filled in.

    Raises
    ------
    ParameterError
        An unknown ``"dmpc.*"`` key (with a did-you-mean) or a value out of range.
    """
    out = {k: v[0] for k, v in DMPC_OPTIONS.items()}
    for key, value in options.items():
        if not (isinstance(key, str) and key.startswith("dmpc.")):
            continue
        name = key[5:]
        if name not in DMPC_OPTIONS:
            raise ParameterError(f"solver_options: unknown dmpc option {key!r}{_hint(name, DMPC_OPTIONS, 'dmpc.')}; "
                                 f"dmpc options are {sorted('dmpc.' + k for k in DMPC_OPTIONS)}")  # fmt: skip
        want = DMPC_OPTIONS[name][1]
        if name in ("step_tol", "defect_tol"):
            if not _real(value) or not (math.isfinite(value) and value > 0):
                raise ParameterError(f"solver_options[{key!r}] must be {want}, got {value!r}")
            out[name] = float(value)
        elif name == "max_iter":
            if not _integer(value) or int(value) < 1:
                raise ParameterError(f"solver_options[{key!r}] must be {want}, got {value!r}")
            out[name] = int(value)
        elif name == "fallback":
            if value not in FALLBACKS:
                raise ParameterError(f"solver_options[{key!r}] must be {want}, got {value!r}")
            out[name] = value
    return out


# ---------------------------------------------------------------------------- IPOPT's registry
@dataclass(frozen=True)
class IpoptOption:
    """One IPOPT option as its documentation states it.

    Attributes
    ----------
    name : str
    kind : {"integer", "real", "string"}
    low, high : float or None
        Bounds of a numeric option (``None``: unbounded).
    low_strict, high_strict : bool
        Whether the bound itself is excluded.
    values : tuple of str or None
        Allowed settings of a string option (``None``: any string).
    """

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    low_strict: bool = False
    high_strict: bool = False
    values: tuple[str, ...] | None = None

    def check(self, key: str, value: Any) -> Any:
        """Return ``value`` as IPOPT takes it (int, float or str); raise :class:`ParameterError` if it does not."""
        if self.kind == "string":
            if not isinstance(value, str):
                raise ParameterError(f"solver_options[{key!r}] must be a string{self._values()}, got {value!r}")
            if self.values is not None and value.lower() not in {v.lower() for v in self.values}:
                close = difflib.get_close_matches(value, list(self.values), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ParameterError(f"solver_options[{key!r}] = {value!r} is not a setting of IPOPT's {self.name}"
                                     f"{hint}{self._values()}")  # fmt: skip
            return str(value)
        ok = _integer(value) if self.kind == "integer" else _real(value)
        if not ok:
            kind = "an integer" if self.kind == "integer" else "a number"
            raise ParameterError(f"solver_options[{key!r}] must be {kind}{self._range()}, got {value!r}")
        v = float(value)
        lo_bad = self.low is not None and (v <= self.low if self.low_strict else v < self.low)
        hi_bad = self.high is not None and (v >= self.high if self.high_strict else v > self.high)
        if math.isnan(v) or lo_bad or hi_bad:
            raise ParameterError(f"solver_options[{key!r}] = {value!r} is out of the range of IPOPT's "
                                 f"{self.name}{self._range()}")  # fmt: skip
        return int(v) if self.kind == "integer" else v

    def _values(self) -> str:
        return "" if self.values is None else f"; IPOPT takes {list(self.values)}"

    def _range(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"{self.low:g} {'<' if self.low_strict else '<='} {self.name}")
        if self.high is not None:
            parts.append(f"{self.name} {'<' if self.high_strict else '<='} {self.high:g}")
        return f" ({' and '.join(parts)})" if parts else ""


#: Options IPOPT takes but does not list in its documentation.
_UNDOCUMENTED = {"sb": IpoptOption("sb", "string", values=("yes", "no"))}

_DOC_SCRIPT = """
import casadi as ca
x = ca.SX.sym("x")
opts = {"ipopt.print_options_documentation": "yes", "ipopt.print_options_mode": "doxygen",
        "ipopt.print_advanced_options": "yes", "print_time": False}
ca.nlpsol("doc", "ipopt", {"x": x, "f": x ** 2}, opts)(x0=1)
"""


@functools.lru_cache(maxsize=1)
def ipopt_registry() -> dict[str, IpoptOption]:
    """Return IPOPT's options (name -> :class:`IpoptOption`), read from IPOPT's own documentation.

    The documentation is printed by IPOPT (``print_options_documentation``) in a child process, parsed
    and cached per CasADi version under ``$XDG_CACHE_HOME/dmpc`` (an empty dict when it cannot be read:
    then only CasADi's own check of the option names applies).
    """
    import casadi as ca

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = Path(base) / "dmpc" / f"ipopt-options-{ca.__version__}.json"
    try:
        raw = json.loads(path.read_text())
        return {**{k: IpoptOption(**v) for k, v in raw.items()}, **_UNDOCUMENTED}
    except (OSError, ValueError, TypeError):
        pass
    try:
        res = subprocess.run([sys.executable, "-c", _DOC_SCRIPT], capture_output=True, text=True, timeout=120,
                             check=False)  # fmt: skip
        table = parse_documentation(res.stdout)
    except (OSError, subprocess.SubprocessError):
        table = {}
    if len(table) > 50:  # a plausible registry: keep it
        table.update(_UNDOCUMENTED)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "w") as fh:
                json.dump({k: v.__dict__ for k, v in table.items()}, fh)
            os.replace(tmp, path)
        except OSError:
            pass
    return table


_NUM = r"[-+]?(?:\d+\.?\d*(?:e[-+]?\d+)?|\d*\.\d+(?:e[-+]?\d+)?|10<sup>[-+]?\d+</sup>)"


def _number(text: str) -> float:
    m = re.fullmatch(r"10<sup>([-+]?\d+)</sup>", text)
    return 10.0 ** int(m.group(1)) if m else float(text)


def parse_documentation(text: str) -> dict[str, IpoptOption]:
    """Parse IPOPT's option documentation (``print_options_mode doxygen``) into a registry."""
    out: dict[str, IpoptOption] = {}
    for block in re.split(r"\\anchor OPT_", text)[1:]:
        m = re.match(r"(\w+)\s*\n<strong>(\w+)</strong>", block)
        if not m:
            continue
        name = m.group(2)
        kind_m = re.search(r"this (integer|real|string) option", block)
        if kind_m is None:
            continue
        kind = kind_m.group(1)
        if kind == "string":
            vals = re.findall(r"^ - ([^:\n]+?):", block, flags=re.M)
            values = None if not vals or "*" in vals else tuple(v.strip() for v in vals)
            out[name] = IpoptOption(name, kind, values=values)
            continue
        rng = re.search(r"valid range for this (?:integer|real) option is (.+?) and its default", block, flags=re.S)
        low = high = None
        low_strict = high_strict = False
        if rng:
            expr = rng.group(1).replace("&le;", "<=").replace("&lt;", "<").replace("&ge;", ">=")
            lo_m = re.match(rf"\s*({_NUM})\s*(<=|<)\s*{name}", expr)
            hi_m = re.search(rf"{name}\s*(<=|<)\s*({_NUM})\s*$", expr.strip())
            if lo_m:
                low, low_strict = _number(lo_m.group(1)), lo_m.group(2) == "<"
            if hi_m:
                high, high_strict = _number(hi_m.group(2)), hi_m.group(1) == "<"
        out[name] = IpoptOption(name, kind, low, high, low_strict, high_strict)
    return out


# ---------------------------------------------------------------------------- the check
def check_solver_options(options: Mapping[str, Any], nlpsol_keys: set[str]) -> dict[str, Any]:
    """Return the ``nlpsol`` options of ``options`` (IPOPT's as ``"ipopt.<name>"``), every key and value checked.

    Parameters
    ----------
    options : mapping
        The user's ``solver_options`` (``"dmpc.*"`` keys are skipped: :func:`dmpc_options` checks them).
    nlpsol_keys : set of str
        Plain keys that are ``nlpsol`` options even where IPOPT has an option of the same name.

    Raises
    ------
    ParameterError
        An unknown option (with a did-you-mean over IPOPT's and CasADi's names), a value IPOPT or
        CasADi does not take.
    """
    import casadi as ca

    registry: dict[str, IpoptOption] | None = None
    out: dict[str, Any] = {}
    items = list(options.items())
    for key, value in items:
        if not isinstance(key, str):
            raise ParameterError(f"solver_options keys must be strings, got {key!r}")
        if key.startswith("dmpc."):
            continue
        if key == "ipopt":  # a nested dict of IPOPT options, as CasADi takes it
            if not isinstance(value, Mapping):
                raise ParameterError(f"solver_options['ipopt'] must be a mapping of IPOPT options, got {value!r}")
            items.extend((f"ipopt.{k}", v) for k, v in value.items())
            continue
        if key.startswith("ipopt."):
            name = key[6:]
            registry = ipopt_registry() if registry is None else registry
            out[key] = _check_ipopt(registry, key, name, value)
            continue
        if key in nlpsol_keys or (_nlpsol_type(ca, key) is not None and key not in _registry_or_empty(registry)):
            _check_nlpsol(ca, key, value)
            out[key] = value
            continue
        registry = ipopt_registry() if registry is None else registry
        if registry and key not in registry:
            names = [*registry, *ca.nlpsol_options("ipopt"), *nlpsol_keys]
            raise ParameterError(f"solver_options: {key!r} is neither an IPOPT nor a CasADi nlpsol option"
                                 f"{_hint(key, names)}")  # fmt: skip
        out[f"ipopt.{key}"] = _check_ipopt(registry, f"ipopt.{key}", key, value)
    return out


def _registry_or_empty(registry: dict[str, IpoptOption] | None) -> dict[str, IpoptOption]:
    return registry or {}


def _check_ipopt(registry: dict[str, IpoptOption], key: str, name: str, value: Any) -> Any:
    if not registry:
        return value  # no registry: CasADi's check at construction names a wrong option
    opt = registry.get(name)
    if opt is None:
        raise ParameterError(f"solver_options: IPOPT has no option {name!r}{_hint(name, registry)}")
    return opt.check(key, value)


def _nlpsol_type(ca: Any, key: str) -> str | None:
    try:
        return str(ca.nlpsol_option_type("ipopt", key))
    except RuntimeError:
        return None


def _check_nlpsol(ca: Any, key: str, value: Any) -> None:
    kind = _nlpsol_type(ca, key)
    if kind is None:
        raise ParameterError(f"solver_options: CasADi's nlpsol has no option {key!r}"
                             f"{_hint(key, ca.nlpsol_options('ipopt'))}")  # fmt: skip
    if kind == "OT_BOOL" and not isinstance(value, bool):
        raise ParameterError(f"solver_options[{key!r}] must be True or False, got {value!r}")


def _hint(name: str, names: Any, prefix: str = "") -> str:
    close = difflib.get_close_matches(str(name), list(names), n=1)
    return f" (did you mean {prefix + close[0]!r}?)" if close else ""


def _real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _integer(value: Any) -> bool:
    if not _real(value):
        return False
    return isinstance(value, numbers.Integral) or (math.isfinite(value) and float(value).is_integer())
