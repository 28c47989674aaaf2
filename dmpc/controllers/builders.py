"""Rebuild the built-in controller kinds from their specs (the inverse of ``describe()``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..errors import ParameterError, ParameterTypeError
from ..models import LinearModel, double_integrator, single_integrator
from .mpc import CondensedMPC
from .nmpc import UnicycleNMPC
from .registry import register_builder

_MPC_KEYS = {"type", "form", "Hp", "Hu", "model", "Q", "R", "Qf", "S", "u_bounds", "du_bounds", "x_bounds",
             "soft_state", "soft_penalty", "solver_settings", "nz", "nc"}  # fmt: skip
_NMPC_KEYS = {"type", "T", "Hp", "Q", "R", "Qf", "S", "v_bounds", "omega_bounds", "dv_bounds", "domega_bounds",
              "u_bounds", "du_bounds", "x_bounds", "shooting", "collision_radius", "max_neighbors",
              "collision_margin", "slack_weight", "substeps", "solver_options", "feedforward", "warm_start",
              "consistency", "restarts", "slack_tol", "keep_right", "keep_right_range", "method"}  # fmt: skip


def _check_keys(spec: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(set(spec) - known)
    if unknown:
        raise ParameterError(f"{spec.get('type')} spec has unknown keys {unknown}; known: {sorted(known)}")


def _box(value: Any) -> Any:
    """Return a ``[lower, upper]`` pair of a spec as the tuple the controllers validate (anything else as is)."""
    return tuple(value) if isinstance(value, list) else value


def model_from_spec(spec: Mapping[str, Any]) -> LinearModel:
    """Return a linear model from ``{"A", "B", "T", ...}`` or ``{"kind": "single_integrator", ...}``."""
    if not isinstance(spec, Mapping):
        raise ParameterTypeError(f"a model spec is a mapping ({{'A', 'B', 'T'}} or {{'kind': ...}}), got {spec!r}")
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if kind is None:
        return LinearModel.from_description(spec)
    factories = {"single_integrator": single_integrator, "double_integrator": double_integrator}
    if not isinstance(kind, str) or kind not in factories:
        raise ParameterError(f"model kind must be one of {sorted(factories)}, got {kind!r}")
    return factories[kind](**spec)


@register_builder("CondensedMPC")
def build_condensed(spec: Mapping[str, Any]) -> CondensedMPC:
    """Return a :class:`CondensedMPC` from its spec."""
    _check_keys(spec, _MPC_KEYS)
    kwargs = {k: spec[k] for k in ("Q", "R", "Qf", "S", "soft_state", "soft_penalty", "solver_settings")
              if spec.get(k) is not None}  # fmt: skip
    kwargs.update({k: _box(spec.get(k)) for k in ("u_bounds", "du_bounds", "x_bounds")})
    missing = [k for k in ("model", "Hp", "Hu") if k not in spec]
    if missing:
        raise ParameterError(f"CondensedMPC spec has no {', '.join(missing)}")
    return CondensedMPC(model_from_spec(spec["model"]), spec["Hp"], spec["Hu"], form=spec.get("form", "incremental"),
                        **kwargs)  # fmt: skip


@register_builder("UnicycleNMPC")
def build_nmpc(spec: Mapping[str, Any]) -> UnicycleNMPC:
    """Return a :class:`UnicycleNMPC` from its spec."""
    _check_keys(spec, _NMPC_KEYS)
    derived = {"type", "u_bounds", "du_bounds", "x_bounds"}
    kwargs = {k: v for k, v in spec.items() if k not in derived}
    for key in ("v_bounds", "omega_bounds", "dv_bounds", "domega_bounds"):
        if kwargs.get(key) is not None:
            kwargs[key] = tuple(float(v) for v in kwargs[key])
    return UnicycleNMPC(**kwargs)
