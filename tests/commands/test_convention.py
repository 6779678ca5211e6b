"""One CLI convention for every verb: its options are the fields of its frozen dataclasses.

Every option of every verb (and of every ``wcd bench`` benchmark and ``wcd testbed`` action) is
a field of a frozen ``...Args`` dataclass of its module, as ``--field`` or ``--prefix.field``,
with a docstring; ``--help`` lists every field.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import typing

import pytest

from wcd.bench import BENCHMARKS
from wcd.cli import VERBS, main
from wcd.config import add_config_args, field_docs

MODULES = [module for module, _ in VERBS.values()] + [m for m, _ in BENCHMARKS.values()]


def _args_classes(module_name: str) -> list[type]:
    module = importlib.import_module(module_name)
    return [
        obj
        for name, obj in vars(module).items()
        if name.endswith("Args")
        and dataclasses.is_dataclass(obj)
        and isinstance(obj, type)
        and obj.__module__ == module_name
    ]


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """`parser` and every subcommand parser below it."""
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out.extend(_parsers(sub))
    return out


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {
        action.dest
        for p in _parsers(parser)
        for action in p._actions
        if not isinstance(action, argparse._SubParsersAction | argparse._HelpAction)
    }


def _fields(cls: type, prefix: str = "") -> set[str]:
    hints = typing.get_type_hints(cls)
    out: set[str] = set()
    for f in dataclasses.fields(cls):
        name = f"{prefix}.{f.name}" if prefix else f.name
        if dataclasses.is_dataclass(hints[f.name]):
            out |= _fields(hints[f.name], name)
        else:
            out.add(name)
    return out


@pytest.mark.parametrize("module_name", [m for m in MODULES if m != "wcd.commands.bench"])
def test_every_option_is_a_field_of_the_verbs_args_dataclass(module_name) -> None:
    classes = _args_classes(module_name)
    assert classes, f"{module_name} declares its options in no frozen ...Args dataclass"
    for cls in classes:
        assert cls.__dataclass_params__.frozen, cls  # type: ignore[attr-defined]
        undocumented = [f.name for f in dataclasses.fields(cls) if not field_docs(cls).get(f.name)]
        assert not undocumented, f"{cls.__name__}: fields without a docstring: {undocumented}"
    parser = argparse.ArgumentParser()
    importlib.import_module(module_name).add_arguments(parser)
    expected = set().union(*(_fields(cls) for cls in classes))
    assert _options(parser) == expected


@pytest.mark.parametrize("module_name", MODULES)
def test_help_lists_every_field(module_name) -> None:
    parser = argparse.ArgumentParser()
    importlib.import_module(module_name).add_arguments(parser)
    text = "\n".join(p.format_help() for p in _parsers(parser))
    for cls in _args_classes(module_name):
        reference = argparse.ArgumentParser()
        add_config_args(reference, cls)
        for action in reference._actions[1:]:
            shown = action.option_strings[0] if action.option_strings else action.metavar
            assert str(shown) in text, (module_name, shown)


def test_hyphens_in_option_names_are_underscores(tmp_path, capsys) -> None:
    # the spellings of earlier versions still parse: --no-progress, --max-steps, --progress-head
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--list-configs", "--sweep.max-steps", "x"])
    assert exc.value.code == 2 and "--sweep.max_steps: invalid int value" in capsys.readouterr().err
    assert main(["eval", "--list-configs"]) == 0
    assert "v2-hard" in capsys.readouterr().out
