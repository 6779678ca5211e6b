"""Frozen-dataclass configs and their command-line overrides.

Every config in WCD is a frozen dataclass whose fields carry an attribute docstring (a string
literal right below the field). `add_config_args` turns such a class, nested dataclasses
included, into ``--prefix.field`` options whose help text is that docstring, and
`config_from_args` builds the instance back from the parsed namespace.

A field added after configs of its class were first stored carries `LATER` as its metadata:
`stored_dict` leaves it out while it holds its default, so that a config stored before the field
existed (a sweep's fingerprint, a testbed's testbed.json) is still the same config.
"""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import functools
import inspect
import itertools
import textwrap
import types
import typing
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

LATER: types.MappingProxyType[str, bool] = types.MappingProxyType({"later": True})
"""Field metadata of a field added after configs of its class were stored (see `stored_dict`)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass, read from its source: {field name: text}."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        class_def = tree.body[0]
        assert isinstance(class_def, ast.ClassDef)
        for node, nxt in itertools.pairwise(class_def.body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _resolved_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_dataclass_type(tp: Any) -> typing.TypeGuard[type[DataclassInstance]]:
    """Whether the resolved annotation `tp` is a dataclass (a nested config)."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _scalar_parser(tp: Any) -> tuple[Any, dict[str, Any]]:
    """The argparse `type` and extra kwargs for a scalar annotation."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        return type(choices[0]), {"choices": choices}
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner, extra = _scalar_parser(args[0])

        def parse_optional(text: str) -> Any:
            return None if text.lower() == "none" else inner(text)

        return parse_optional, extra
    if origin is tuple:
        (elem,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        return (lambda text: tuple(elem(x) for x in text.split(",") if x)), {}
    if tp is bool:
        return _parse_bool, {}
    return tp, {}


def _parse_bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false), got {text!r}")


def add_config_args(
    parser: argparse.ArgumentParser, cls: type[DataclassInstance], prefix: str
) -> None:
    """Add one ``--{prefix}.{field}`` option per (nested) field of the dataclass `cls`.

    Defaults are left unset (None) so that only the options given on the command line override
    the defaults of the dataclass.
    """
    hints = _resolved_hints(cls)
    docs = field_docs(cls)
    group = parser.add_argument_group(f"{prefix} ({cls.__name__})")
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        name = f"{prefix}.{f.name}"
        if _is_dataclass_type(tp):
            add_config_args(parser, tp, name)
            continue
        parse, extra = _scalar_parser(tp)
        default = f.default if f.default is not dataclasses.MISSING else "(required)"
        group.add_argument(
            f"--{name}",
            dest=name,
            type=parse,
            default=None,
            # argparse formats help with %-interpolation: a literal % in a docstring must be doubled
            help=f"{docs.get(f.name, '')} [default: {default}]".replace("%", "%%"),
            **extra,
        )


def config_from_args(
    cls: type[T], args: argparse.Namespace, prefix: str, base: T | None = None
) -> T:
    """Build `cls` from parsed options, starting from `base` (or the class defaults)."""
    hints = _resolved_hints(cls)
    current = base if base is not None else cls()
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = f"{prefix}.{f.name}"
        tp = hints[f.name]
        if _is_dataclass_type(tp):
            changes[f.name] = config_from_args(tp, args, name, getattr(current, f.name))
            continue
        value = getattr(args, name, None)
        if value is not None:
            changes[f.name] = value
    return dataclasses.replace(current, **changes)


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) dataclass config."""
    return dataclasses.asdict(config)


def stored_dict(config: Any) -> dict[str, Any]:
    """`to_dict` without the `LATER` fields that hold their default, at every level: what a
    config stored before those fields existed reads back as."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.metadata.get("later") and value == _default(f):
            continue
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[f.name] = stored_dict(value)
        else:
            out[f.name] = copy.deepcopy(value)
    return out


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Inverse of `to_dict`; unknown keys raise a ValueError naming them."""
    hints = _resolved_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        tp = hints[key]
        if _is_dataclass_type(tp) and isinstance(value, dict):
            kwargs[key] = from_dict(tp, value)
        elif typing.get_origin(tp) is tuple and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)
