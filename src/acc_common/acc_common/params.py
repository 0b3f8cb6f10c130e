"""Declare a core's frozen config as ROS parameters, and keep the two in step.

Each field created with :func:`acc_common.config.param` becomes a parameter of the same name with
a ``ParameterDescriptor`` (description, and a range for scalars).  rclpy enforces the range when
the parameter is declared (a bad value in a YAML file fails at start-up) and when it is set; the
cross-field checks of the config's ``__post_init__`` run in an on-set callback that refuses the
change with the config's own message.  Vector fields are ``double[]`` parameters whose element
range is in the description and checked by the config.
"""

from __future__ import annotations

from typing import Any, Callable, Generic, Mapping, Type, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node

from acc_common.config import ConfigError, field_specs, replace

C = TypeVar('C')

_BIG = 1.0e300


def comma_list(text: str) -> list[str]:
    """``" /a, /b ,"`` -> ``['/a', '/b']``: a string parameter holding a comma-separated list."""
    return [part.strip() for part in text.split(',') if part.strip()]


def descriptor_for(name: str, default: Any, meta: Mapping) -> ParameterDescriptor:
    """The ParameterDescriptor of one config field."""
    lo, hi = meta.get('lo'), meta.get('hi')
    desc = ParameterDescriptor(name=name, description=meta['description'])
    if isinstance(default, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(default, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        if lo is not None or hi is not None:
            desc.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**62),
                                               to_value=int(hi if hi is not None else 2**62),
                                               step=1)]
    elif isinstance(default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        if lo is not None or hi is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo if lo is not None else -_BIG),
                to_value=float(hi if hi is not None else _BIG), step=0.0)]
    elif isinstance(default, tuple):
        desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        bounds = f' [{lo}, {hi}] each' if lo is not None or hi is not None else ''
        size = f', {meta["size"]} elements' if meta.get('size') else ''
        desc.description = f'{meta["description"]}{size}{bounds}'
    else:
        desc.type = ParameterType.PARAMETER_STRING
    return desc


def _value(parameter_value: Any, default: Any) -> Any:
    if isinstance(default, tuple):
        return tuple(float(v) for v in parameter_value)
    if isinstance(default, float) and isinstance(parameter_value, int):
        return float(parameter_value)
    return parameter_value


class ConfigParameters(Generic[C]):
    """The parameters of one config class on a node, and the current validated config.

    Parameters
    ----------
    node
        The node that owns the parameters.
    cls
        A frozen config dataclass whose fields were declared with ``param``.
    on_change
        Called with the new config after a runtime change was accepted.
    """

    def __init__(self, node: Node, cls: Type[C], on_change: Callable[[C], None] | None = None):
        self._node = node
        self._specs = {f.name: f for f in field_specs(cls)}
        values = {}
        for name, spec in self._specs.items():
            declared = node.declare_parameter(name, spec.default,
                                              descriptor_for(name, spec.default, spec.metadata))
            values[name] = _value(declared.value, spec.default)
        try:
            self.config: C = cls(**values)
        except ConfigError as err:
            raise ConfigError(f'{node.get_name()}: refused parameters: {err}') from err
        self._on_change = on_change
        self._candidate: C | None = None
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _validate(self, parameters: list) -> SetParametersResult:
        changes = {p.name: _value(p.value, self._specs[p.name].default)
                   for p in parameters if p.name in self._specs}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            self._candidate = replace(self.config, **changes)
        except (ConfigError, TypeError, ValueError) as err:
            self._candidate = None
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list) -> None:
        if self._candidate is None or not any(p.name in self._specs for p in parameters):
            return
        self.config, self._candidate = self._candidate, None
        self._node.get_logger().info(
            'parameters changed: ' + ', '.join(f'{p.name}={p.value}' for p in parameters
                                               if p.name in self._specs))
        if self._on_change is not None:
            self._on_change(self.config)


def declare_plain(node: Node, name: str, default: Any, description: str,
                  lo: float | None = None, hi: float | None = None) -> Any:
    """Declare one node-level parameter (not part of a core config) and return its value.

    Node-level parameters are read once, at start-up (wiring, timeouts, the scenario), so they
    are read-only: ``ros2 param set`` on one is refused instead of saying "successful" and
    changing nothing.
    """
    meta = {'description': description, 'lo': lo, 'hi': hi, 'size': None}
    descriptor = descriptor_for(name, default, meta)
    descriptor.read_only = True
    descriptor.description = f'{descriptor.description} (read at start-up only)'
    value = node.declare_parameter(name, default, descriptor).value
    return _value(value, default)


def refuse_unknown_parameters(node: Node) -> None:
    """Raise :class:`ConfigError` when the node was given a parameter it does not declare
    (a typo in a parameters file, ``time_headway`` for ``time_headway_s``), naming the nearest
    declared one: rclpy ignores such overrides, so the drive would run on defaults."""
    refuse_undeclared(node.get_name(), node._parameter_overrides, node._parameters)


def refuse_undeclared(node_name: str, names, declared, where: str = '') -> None:
    """Raise :class:`ConfigError` in one line when ``names`` holds a name not in
    ``declared``, naming the nearest declared one for each."""
    import difflib
    declared = set(declared)
    unknown = sorted(set(names) - declared)
    if not unknown:
        return
    hints = []
    for name in unknown:
        near = difflib.get_close_matches(name, declared, n=1, cutoff=0.5)
        hints.append(f'{name!r}' + (f' (did you mean {near[0]!r}?)' if near else ''))
    raise ConfigError(f'{where}{node_name}: unknown parameter{"s" if len(unknown) > 1 else ""} '
                      f'{", ".join(hints)}')

