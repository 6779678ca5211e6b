"""Frozen-dataclass configs and their command-line overrides.

Every config in WCD is a frozen dataclass whose fields carry an attribute docstring (a string
literal right below the field). `add_config_args` turns such a class, nested dataclasses
included, into ``--prefix.field`` options whose help text is that docstring, and
`config_from_args` builds the instance back from the parsed namespace. Every verb of `wcd` is
one such class: its own fields are ``--field`` (the empty prefix), its nested configs
``--prefix.field``. Option names are the field names; ``-`` and ``_`` are the same in them
(`normalize_options`). Tuples are comma-separated, booleans take true/false or stand alone for
true, ``None`` sets an optional field to None. docs/configs.md compares this with tyro.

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

POSITIONAL: types.MappingProxyType[str, bool] = types.MappingProxyType({"positional": True})
"""Field metadata of a verb's field given without its option name (``wcd report RESULTS``)."""


def option_name(prefix: str, name: str) -> str:
    """The option (without ``--``) and the namespace key of field `name` under `prefix`."""
    return f"{prefix}.{name}" if prefix else name


def normalize_options(argv: list[str]) -> list[str]:
    """`argv` with ``-`` read as ``_`` in option names: ``--no-progress`` is ``--no_progress``,
    ``--sweep.max-steps`` is ``--sweep.max_steps``. Values and ``-h`` are left as they are."""
    out = []
    for token in argv:
        if token.startswith("--") and len(token) > 2:
            name, eq, value = token[2:].partition("=")
            token = "--" + name.replace("-", "_") + eq + value
        out.append(token)
    return out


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
    """The argparse `type` and extra kwargs (choices, metavar) for a scalar annotation."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        return type(choices[0]), {"choices": choices}
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner, extra = _scalar_parser(args[0])

        def parse_optional(text: str) -> Any:
            return None if text.lower() == "none" else inner(text)

        parse_optional.__name__ = getattr(inner, "__name__", "value")
        return parse_optional, extra
    if origin is tuple:
        (elem,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        parse_elem, _ = _scalar_parser(elem)

        def parse_tuple(text: str) -> tuple[Any, ...]:
            return tuple(parse_elem(x.strip()) for x in text.split(",") if x.strip())

        parse_tuple.__name__ = f"comma-separated {getattr(elem, '__name__', 'value')}"
        name = getattr(elem, "__name__", "X").upper()
        return parse_tuple, {"metavar": f"{name},..."}
    if tp is bool:
        return _parse_bool, {}
    return tp, {"metavar": getattr(tp, "__name__", "VALUE").upper()}


def _parse_bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false), got {text!r}")


def add_config_args(
    parser: argparse.ArgumentParser,
    cls: type[DataclassInstance],
    prefix: str = "",
    defaults: Any = None,
) -> None:
    """Add one ``--{prefix}.{field}`` option per (nested) field of the dataclass `cls`
    (``--{field}`` where `prefix` is empty).

    Defaults are left unset (None) so that only the options given on the command line override
    the defaults of the dataclass; a field without a default is a required option, a
    `POSITIONAL` one an argument without an option name. The help shows the defaults of
    `defaults` (an instance of `cls`; default: the class's own), so that a nested config whose
    parent's factory sets other values shows those.
    """
    hints = _resolved_hints(cls)
    docs = field_docs(cls)
    title = f"{prefix} ({cls.__name__})" if prefix else f"options ({cls.__name__})"
    group = parser.add_argument_group(title)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        name = option_name(prefix, f.name)
        default = _default(f) if defaults is None else getattr(defaults, f.name)
        if _is_dataclass_type(tp):
            add_config_args(parser, tp, name, None if default is dataclasses.MISSING else default)
            continue
        parse, extra = _scalar_parser(tp)
        doc = docs.get(f.name, "")
        if f.metadata.get("positional"):
            kwargs: dict[str, Any] = {"nargs": "?"} if default is not dataclasses.MISSING else {}
            extra = {**extra, "metavar": name.upper()}
            group.add_argument(name, type=parse, help=_escaped(doc), **kwargs, **extra)
            continue
        if tp is bool:  # --flag alone is true; --flag false also works
            extra = {**extra, "nargs": "?", "const": True, "metavar": "BOOL"}
        required = default is dataclasses.MISSING
        group.add_argument(
            f"--{name}",
            dest=name,
            type=parse,
            default=None,
            action=_StoreGiven,
            required=required,
            help=_escaped(f"{doc} [{'required' if required else f'default: {_shown(default)}'}]"),
            **extra,
        )


GIVEN = "_wcd_given"
"""The namespace attribute holding the options given on the command line (`option_given`)."""


class _StoreGiven(argparse.Action):
    """argparse's store, which also records that the option was given: ``--x None`` sets a
    field to None, where an option not given leaves the field as it is."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, GIVEN, {*getattr(namespace, GIVEN, ()), self.dest})


def option_given(args: argparse.Namespace, name: str) -> bool:
    """Whether the option `name` (``model.tasks``) was given on the command line."""
    return name in getattr(args, GIVEN, ())


def _escaped(text: str) -> str:
    """argparse formats help with %-interpolation: a literal % must be doubled."""
    return text.replace("%", "%%")


def _shown(value: Any) -> str:
    """A default as the command line writes it: tuples comma-separated."""
    if isinstance(value, tuple):
        return ",".join(map(str, value)) or "(empty)"
    return str(value)


def config_from_args(
    cls: type[T], args: argparse.Namespace, prefix: str = "", base: T | None = None
) -> T:
    """Build `cls` from parsed options, starting from `base` (or the class defaults)."""
    hints = _resolved_hints(cls)
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = option_name(prefix, f.name)
        tp = hints[f.name]
        if _is_dataclass_type(tp):
            inner = getattr(base, f.name) if base is not None else _default(f)
            inner = None if inner is dataclasses.MISSING else inner
            changes[f.name] = config_from_args(tp, args, name, inner)
            continue
        value = getattr(args, name, None)
        if value is not None or option_given(args, name):  # --x None sets a field to None
            changes[f.name] = value
    return dataclasses.replace(base, **changes) if base is not None else cls(**changes)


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
