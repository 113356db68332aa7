"""ROS parameters from ROS-free setting specs (:mod:`panel_flutter_ros.settings`).

:func:`declare_params` declares a spec on a node with descriptors (description with unit,
ranges, read-only flag) and installs an on-set-parameters callback that rejects invalid values
with a reason (what ``ros2 param set`` prints).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..settings import Setting

__all__ = ["ParamStore", "ParameterError", "declare_params", "descriptor", "overrides_list"]


class ParameterError(ValueError):
    """An invalid parameter value at start-up (the reason is the message)."""


def descriptor(name: str, s: Setting) -> ParameterDescriptor:
    """The ParameterDescriptor of a setting (two-sided bounds also as a range, for rqt sliders)."""
    text = s.description + (f" [{s.unit}]" if s.unit else "")
    d = ParameterDescriptor(name=name, description=text, additional_constraints=s.constraints(),
                            read_only=s.read_only)
    if s.lo is not None and s.hi is not None:
        if s.type_ is float:
            d.floating_point_range = [FloatingPointRange(from_value=float(s.lo), to_value=float(s.hi), step=0.0)]
        elif s.type_ is int:
            d.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=0)]
    return d


class ParamStore(Mapping):
    """Current values of the declared parameters (read-only mapping; updated after a change was applied)."""

    def __init__(self, values: dict[str, Any]):
        self._values = values

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)


Validator = Callable[[dict[str, Any], dict[str, Any]], "str | None"]


def overrides_list(overrides: Mapping[str, Any] | Sequence[Parameter] | None) -> list[Parameter] | None:
    """``{'lambda': 300.0}`` or a list of rclpy Parameters -> list of Parameters (for Node.__init__)."""
    if overrides is None:
        return None
    if isinstance(overrides, Mapping):
        return [Parameter(k, value=v) for k, v in overrides.items()]
    return list(overrides)


def declare_params(node: Node, spec: Mapping[str, Setting], *, validate: Validator | None = None,
                   apply: Validator | None = None) -> ParamStore:
    """Declare ``spec`` on ``node``, validate the initial values, and guard later changes.

    ``validate(merged, changed)`` (pure) and ``apply(merged, changed)`` (side effects: the node
    takes the new values into use; keep it cheap — hand slow work to a worker) return a reason
    string to reject the change, or None. ``merged`` holds every declared value with the proposed
    ones substituted; ``changed`` only the proposed ones. Each value is first checked against its
    :class:`Setting`. Invalid initial values (overrides, ``--params-file``) raise
    :class:`ParameterError`; later changes are rejected with the reason. ``apply`` is not called
    for the initial values.
    """
    names = list(spec)
    try:
        params = node.declare_parameters("", [(n, spec[n].default, descriptor(n, spec[n])) for n in names])
    except InvalidParameterValueException as exc:  # an override outside a descriptor range: our reason
        name = str(exc).rsplit(": ", 1)[-1]  # rclpy appends the parameter name
        value = _override_value(node, name)
        reason = spec[name].check(name, value) if name in spec and value is not None else None
        raise ParameterError(f"invalid parameter {reason or exc}") from None
    except Exception as exc:  # InvalidParameterTypeException etc.: a wrong type in an override
        if not node.context.ok():
            raise  # shut down by a signal while declaring: not a configuration error
        raise ParameterError(_type_hint(exc, spec)) from None
    values = {p.name: p.value for p in params}
    for n in names:
        reason = spec[n].check(n, values[n])
        if reason:
            raise ParameterError(f"invalid parameter {reason}")
    if validate is not None:
        reason = validate(dict(values), dict(values))
        if reason:
            raise ParameterError(f"invalid parameter {reason}")
    store = ParamStore(values)
    lock = threading.Lock()

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        changed = {p.name: p.value for p in parameters if p.name in spec}
        if not changed:
            return SetParametersResult(successful=True)
        with lock:
            for n, v in changed.items():
                reason = spec[n].check(n, v)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            merged = {**values, **changed}
            for hook in (validate, apply):
                if hook is None:
                    continue
                try:
                    reason = hook(merged, changed)
                except Exception as exc:  # a hook must never take the node down
                    reason = f"{type(exc).__name__}: {exc}"
                if reason:
                    node.get_logger().warning(f"rejected parameter change {changed}: {reason}")
                    return SetParametersResult(successful=False, reason=reason)
            values.update(changed)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return store


def _override_value(node: Node, name: str) -> Any:
    """The value given for ``name`` at start (``-p``, ``--params-file``, overrides), or None."""
    p = node._parameter_overrides.get(name) if hasattr(node, "_parameter_overrides") else None
    return None if p is None else p.value


def _type_hint(exc: Exception, spec: Mapping[str, Setting]) -> str:
    text = str(exc)
    for n, p in spec.items():
        if f"'{n}'" in text or f" {n} " in text or text.startswith(n):
            kind = {float: "a double (write e.g. 300.0, not 300)", int: "an integer", bool: "a bool",
                    str: "a string"}[p.type_]
            return f"parameter {n!r} must be {kind}: {text}"
    return text
