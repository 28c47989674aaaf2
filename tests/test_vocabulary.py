"""One vocabulary across the package (python-control's ``kwargs_test`` idea).

Walks the public signatures of dmpc and fails on a new synonym of a concept
that already has a name (``N`` agents, ``Hp``/``Hu`` horizons, ``T`` the
sampling period, ``leader``/``pinning``, ``success``), and on a parameter the
docstring does not document.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
from collections.abc import Iterator

import pytest

MODULES = [
    "dmpc", "dmpc.controllers", "dmpc.controllers.mpc", "dmpc.controllers.nmpc", "dmpc.plants", "dmpc.transports",
    "dmpc.graphs", "dmpc.models", "dmpc.metrics", "dmpc.strategies", "dmpc.scenarios", "dmpc.fixedtime",
    "dmpc.results",
]  # fmt: skip
if importlib.util.find_spec("zenoh") is not None:
    MODULES.append("dmpc.runtime")

#: concept -> (the name used everywhere, synonyms that must not appear as parameter names)
SYNONYMS = {
    "number of agents": ("N", {"n_agents", "num_agents", "n_robots", "nagents", "agents_count", "n_followers"}),
    "horizons": ("Hp / Hu", {"horizon", "prediction_horizon", "control_horizon", "Np", "Nu", "H", "np_", "nu_"}),
    "sampling period": ("T", {"Ts", "ts", "dt_sample", "sample_time", "sampling_time", "sampling_period"}),
    "leader": ("leader", {"leader_state", "reference_agent", "x0_leader"}),
    "pinning": ("pinning", {"pin", "pins", "pinning_gains", "leader_weights"}),
    "outcome": ("success", {"found", "ok", "converged", "solved"}),
}
#: (qualified name, parameter) kept on purpose, with the reason.
ALLOWED = {
    # SPEC section 9 names this argument of the fixed-time API (stable names: add, do not rename).
    ("sample_period", "fixed-time simulate, SPEC section 9"),
}


def _public_callables() -> Iterator[tuple[str, object]]:
    seen: set[int] = set()
    for modname in MODULES:
        mod = importlib.import_module(modname)
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name, None)
            if obj is None or id(obj) in seen or inspect.ismodule(obj):
                continue
            seen.add(id(obj))
            if inspect.isclass(obj):
                if obj.__module__.split(".")[0] != "dmpc":
                    continue
                yield f"{obj.__module__}.{obj.__qualname__}", obj
                for meth_name, meth in vars(obj).items():
                    if meth_name.startswith("_") or not callable(meth) or isinstance(meth, type):
                        continue
                    yield f"{obj.__module__}.{obj.__qualname__}.{meth_name}", meth
            elif callable(obj) and getattr(obj, "__module__", "").startswith("dmpc"):
                yield f"{obj.__module__}.{name}", obj


def _parameters(obj: object) -> list[str]:
    target = obj.__init__ if inspect.isclass(obj) else obj  # type: ignore[misc]
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]  # fmt: skip


CALLABLES = list(_public_callables())


def test_the_walk_sees_the_public_api() -> None:
    names = {n for n, _ in CALLABLES}
    assert "dmpc.runs.simulate" in names and "dmpc.controllers.mpc.condensed.CondensedMPC" in names
    assert len(CALLABLES) > 100


@pytest.mark.parametrize(("concept", "canonical", "bad"), [(c, *v) for c, v in SYNONYMS.items()])
def test_no_synonyms(concept: str, canonical: str, bad: set[str]) -> None:
    offenders = sorted(
        f"{name}({p})" for name, obj in CALLABLES for p in _parameters(obj)
        if p in bad and p not in {a for a, _ in ALLOWED}
    )  # fmt: skip
    assert not offenders, f"{concept} is called {canonical} in dmpc; these signatures use a synonym: {offenders}"


def test_nmpc_horizon_is_Hp() -> None:
    from dmpc import UnicycleNMPC

    assert "Hp" in _parameters(UnicycleNMPC) and "N" not in _parameters(UnicycleNMPC)


def _documented(obj: object) -> str:
    doc = inspect.getdoc(obj) or ""
    if inspect.isclass(obj):
        doc += "\n" + (inspect.getdoc(obj.__init__) or "")  # type: ignore[misc]
    return doc


def test_every_public_parameter_is_documented() -> None:
    missing = []
    for name, obj in CALLABLES:
        doc = _documented(obj)
        if "Parameters\n" not in doc:
            continue  # short one-line docs (properties, trivial methods) carry their meaning in the line itself
        for p in _parameters(obj):
            if not re.search(rf"(^|[\s,`(]){re.escape(p)}([\s,:`)]|$)", doc, re.M):
                missing.append(f"{name}: {p}")
    assert not missing, "parameters missing from their docstring's Parameters section:\n" + "\n".join(missing)
