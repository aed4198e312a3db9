"""Node parameters backed by a frozen core config dataclass (ARCHITECTURE.md, "Conventions").

:class:`ConfigParameters` declares one ROS parameter per field of a config dataclass
(``DetectorConfig``, ``MatcherConfig``, ...) with a descriptor: the type of the field's
default, the description from the class docstring's ``Attributes:`` section, the choices
of a ``Literal`` field, and a numeric range where the node gives one. The config is built
once from the declared values (so a bad ``--params-file`` fails at start with the core's
message); later updates are refused through ``set_parameters`` results unless the core
config accepts the new set of values as a whole, and the node is told the new config.

Fields whose default is ``None`` are declared with a sentinel the config's
``from_mapping`` maps back to ``None`` (ROS parameters cannot hold ``None``), e.g.
``saturation_level_dn = -1.0`` or ``wand_length_mm = 0.0``. A field that maps names to
numbers (``RefineConfig.distortion_prior_sd``) is declared as one float parameter per
name (``per_key``): ``refine.distortion_prior_sd.k2 = 0.1``, a negative value leaving
the name out of the mapping.

Strict parameters: :func:`strict_parameters`, called once a node has declared
everything, refuses a ``--params-file`` or ``-p`` key the node does not declare unless
another node of the graph declares it (a ``/**`` section feeds every node;
:mod:`mocap_calib.ros.node_parameters`), naming the key and the nearest valid name; and
it refuses, with a reason, a runtime change of a parameter that nothing applies (a
:class:`ConfigParameters` applies its own fields, and the log says from when). So no
parameter is ever accepted and ignored.
"""

from __future__ import annotations

import inspect
import re
import weakref
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import fields
from typing import Any, Generic, Literal, TypeVar, get_args, get_origin, get_type_hints

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from mocap_calib.core.checks import nearest_name
from mocap_calib.core.errors import ConfigError, MocapCalibError
from mocap_calib.ros.node_parameters import ROS_PARAMETERS

__all__ = [
    'ConfigParameters',
    'applied_at_runtime',
    'declare_node_parameter',
    'field_descriptions',
    'parameter_names',
    'strict_parameters',
]

#: Per node: the parameters its ConfigParameters apply at runtime -> from when (weak:
#: nodes come and go).
_APPLIED: weakref.WeakKeyDictionary[Node, dict[str, str]] = weakref.WeakKeyDictionary()

C = TypeVar('C')

_ENTRY = re.compile(r'^(\w+)(?:,\s*\w+)*:\s*(.*)$')


def field_descriptions(cls: type) -> dict[str, str]:
    """Field name -> description from a Google-style ``Attributes:`` docstring section."""
    doc = inspect.cleandoc(cls.__doc__ or '')
    out: dict[str, str] = {}
    inside = False
    current: str | None = None
    for line in doc.splitlines():
        if line.strip() == 'Attributes:':
            inside = True
            continue
        if not inside:
            continue
        if line and not line.startswith(' '):
            break  # next section
        match = (
            _ENTRY.match(line.strip())
            if line.startswith('    ') and not line.startswith('     ')
            else None
        )
        if match:
            current = match.group(1)
            out[current] = match.group(2)
        elif current and line.strip():
            out[current] += ' ' + line.strip()
    return out


def _range(kind: type, bounds: tuple[float, float] | None) -> dict[str, Any]:
    if bounds is None:
        return {}
    low, high = bounds
    if kind is int:
        return {'integer_range': [IntegerRange(from_value=int(low), to_value=int(high), step=1)]}
    return {
        'floating_point_range': [
            FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
        ]
    }


def declare_node_parameter(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = True,
    bounds: tuple[float, float] | None = None,
    constraints: str = '',
) -> Any:
    """Declare one parameter of the node itself (not of a core config); return its value.

    Args:
        node: the node.
        name: parameter name.
        default: default value (its type is the parameter's; a list of str for arrays).
        description: what it means, with its unit.
        read_only: refuse changes after start-up.
        bounds: inclusive numeric range, enforced by rclpy on declaration and update.
        constraints: free-text constraints shown by ``ros2 param describe``.
    """
    descriptor = ParameterDescriptor(
        description=description,
        read_only=read_only,
        additional_constraints=constraints,
        **_range(type(default), bounds),
    )
    return node.declare_parameter(name, default, descriptor).value


class ConfigParameters(Generic[C]):
    """The fields of ``config_cls`` as parameters of ``node``, kept valid.

    Args:
        node: the node to declare on.
        config_cls: a frozen dataclass with a ``from_mapping(params)`` classmethod that
            validates (raising :class:`~mocap_calib.core.errors.ConfigError`).
        bounds: per field, an inclusive ``(low, high)`` range for the descriptor (the
            config's own checks stay authoritative, e.g. for open bounds).
        none_values: per field whose default is ``None``, the value declared instead.
        read_only: fields that cannot change after start-up.
        on_change: called with the new config after an accepted update.
        prefix: parameter name prefix, e.g. ``'sync.'`` (a ``sync:`` mapping in YAML).
        fixed: fields given by the node rather than declared (e.g. camera names).
        only: the fields to declare (default every field not ``fixed``); the others keep
            the dataclass's default (e.g. the nested sections of ``RefineConfig``).
        applies: when an accepted change takes effect, said in the log (rclpy drops the
            reason of a successful ``set_parameters``), e.g. ``'from the next
            calibration'``.
        per_key: per field whose value is ``(name, number)`` pairs, the names it may
            hold: one float parameter ``<field>.<name>`` each, its default the field
            default's number or -1.0; the config gets ``{name: value}`` of those >= 0
            (a negative value = the name left out; the config checks the rest, so 0
            is refused naming ``<field>.<name>``).

    Raises:
        ConfigError: the declared values (defaults or overrides) do not make a valid config.
    """

    def __init__(
        self,
        node: Node,
        config_cls: type[C],
        *,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        none_values: Mapping[str, Any] | None = None,
        read_only: Sequence[str] = (),
        on_change: Callable[[C], None] | None = None,
        prefix: str = '',
        fixed: Mapping[str, Any] | None = None,
        only: Sequence[str] | None = None,
        applies: str = 'at once',
        per_key: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        self._node = node
        self._applies = applies
        self._cls = config_cls
        self._on_change = on_change
        self._prefix = prefix
        self._fixed = dict(fixed or {})
        bounds = dict(bounds or {})
        none_values = dict(none_values or {})
        hints = get_type_hints(config_cls)
        docs = field_descriptions(config_cls)
        per_key = dict(per_key or {})
        self._names: list[str] = []
        self._keys: dict[str, tuple[str, ...]] = {}
        for f in fields(config_cls):  # type: ignore[arg-type]
            if f.name in self._fixed or (only is not None and f.name not in only):
                continue
            if f.name in per_key:
                self._declare_keys(f.name, dict(f.default), per_key.pop(f.name), docs, applies)
                continue
            if f.default is None and f.name not in none_values:
                raise ConfigError(
                    f'{config_cls.__name__}.{f.name}: default None needs a none_values entry'
                )
            default = none_values[f.name] if f.default is None else f.default
            choices = (
                [a for a in get_args(hints[f.name]) if isinstance(a, str)]
                if get_origin(hints[f.name]) is Literal
                else []
            )
            declare_node_parameter(
                node,
                prefix + f.name,
                default,
                docs.get(f.name, ''),
                read_only=f.name in read_only,
                bounds=bounds.pop(f.name, None),
                constraints=f'one of: {", ".join(choices)}' if choices else '',
            )
            self._names.append(f.name)
            if f.name not in read_only:
                _APPLIED.setdefault(node, {})[prefix + f.name] = applies
        if bounds or per_key:
            raise ConfigError(
                f'{config_cls.__name__}: bounds or per_key for unknown fields '
                f'{sorted({*bounds, *per_key})}'
            )
        self._config = self._build({})
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _declare_keys(
        self,
        name: str,
        default: Mapping[str, float],
        keys: Sequence[str],
        docs: Mapping[str, str],
        applies: str,
    ) -> None:
        """One float parameter ``<prefix><name>.<key>`` per key (``per_key``)."""
        for key in keys:
            full = f'{self._prefix}{name}.{key}'
            declare_node_parameter(
                self._node,
                full,
                float(default.get(key, -1.0)),
                f'{key} of {name} (negative = none): {docs.get(name, "")}',
                read_only=False,
            )
            _APPLIED.setdefault(self._node, {})[full] = applies
        self._keys[name] = tuple(keys)

    @property
    def config(self) -> C:
        """The current, validated config."""
        return self._config

    def _build(self, updates: Mapping[str, Any]) -> C:
        """The config from the declared values, ``updates`` (parameter name -> value) over them."""

        def value(name: str) -> Any:
            full = self._prefix + name
            return updates[full] if full in updates else self._node.get_parameter(full).value

        values = {n: value(n) for n in self._names}
        for name, keys in self._keys.items():
            given = {k: value(f'{name}.{k}') for k in keys}
            values[name] = {k: v for k, v in given.items() if not v < 0.0}
        values.update(self._fixed)
        return self._cls.from_mapping(values)  # type: ignore[attr-defined, no-any-return]

    def _mine(self, params: Sequence[Parameter]) -> dict[str, Any]:
        """Parameter name -> new value, for the parameters of this config."""
        n = len(self._prefix)
        keyed = {f'{name}.{k}' for name, keys in self._keys.items() for k in keys}
        return {
            p.name: p.value
            for p in params
            if p.name.startswith(self._prefix)
            and (p.name[n:] in self._names or p.name[n:] in keyed)
        }

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        updates = self._mine(params)
        if updates:
            try:
                self._build(updates)
            except MocapCalibError as err:
                return SetParametersResult(successful=False, reason=str(err))
            except TypeError as err:  # a value of a type the dataclass does not take
                return SetParametersResult(successful=False, reason=f'{updates}: {err}')
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        updates = self._mine(params)
        if not updates:
            return
        self._config = self._build({})
        self._node.get_logger().info(
            f'{self._cls.__name__} updated: {updates}; applies {self._applies}'
        )
        if self._on_change is not None:
            self._on_change(self._config)


def applied_at_runtime(node: Node) -> dict[str, str]:
    """Parameter -> when a runtime change applies, for those a ConfigParameters applies."""
    return dict(_APPLIED.get(node, {}))


def parameter_names(node: Node) -> frozenset[str]:
    """The parameters ``node`` declares, less rclpy's own (:data:`ROS_PARAMETERS`)."""
    names = node.list_parameters([], 0).names
    return frozenset(n for n in names if n not in ROS_PARAMETERS and not _is_qos(n))


def _is_qos(name: str) -> bool:
    return name.startswith('qos_overrides.')


def strict_parameters(node: Node, elsewhere: Collection[str] = ()) -> None:
    """Refuse unknown parameter overrides; refuse runtime changes nothing applies.

    Call once ``node`` has declared all its parameters (at the end of its constructor).

    Args:
        node: the node.
        elsewhere: the parameters of the graph's other nodes (a ``/**`` section of a
            parameters file gives every node every key: those are not this node's typos).

    Raises:
        ConfigError: an override (``--params-file``, ``-p``, ``parameter_overrides``) that
            neither this node nor ``elsewhere`` declares, naming the key and the nearest
            valid name: ``parameter 'methd' of /calibrator: no such parameter (did you
            mean 'method'?)``.
    """
    mine = parameter_names(node)
    known = mine | frozenset(elsewhere)
    overrides = getattr(node, '_parameter_overrides', {})  # rclpy: the merged overrides
    for name in sorted(overrides):
        if name in known or name in ROS_PARAMETERS or _is_qos(name):
            continue
        near = nearest_name(name, mine) or nearest_name(name, known)
        hint = f' (did you mean {near!r}?)' if near else ''
        fqn = node.get_fully_qualified_name()
        raise ConfigError(
            f'parameter {name!r} of {fqn}: no such parameter{hint}; '
            f'`ros2 param list {fqn}` lists them'
        )
    applied = applied_at_runtime(node)

    def refuse_unapplied(params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in applied or param.name not in mine:
                continue  # applied by its ConfigParameters; undeclared: rclpy refuses
            if node.describe_parameter(param.name).read_only:
                continue  # rclpy refuses it, saying so
            return SetParametersResult(
                successful=False,
                reason=f'parameter {param.name!r} is read at start-up only: restart '
                f'{node.get_fully_qualified_name()} with the new value',
            )
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(refuse_unapplied)
