import argparse
import subprocess
import sys
from dataclasses import dataclass, field

import pytest

from wcd.cli import VERBS, main
from wcd.config import (
    LATER,
    POSITIONAL,
    add_config_args,
    config_from_args,
    field_docs,
    from_dict,
    normalize_options,
    stored_dict,
    to_dict,
)
from wcd.planner import PlannerConfig


def test_wcd_help_lists_every_verb():
    out = subprocess.run(
        [sys.executable, "-m", "wcd.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for verb in VERBS:
        assert verb in out


def test_unknown_verb_exits_with_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


@dataclass(frozen=True)
class Inner:
    depth: int = 3
    """How deep."""


@dataclass(frozen=True)
class Outer:
    rate: float = 0.5
    """A rate in [0, 1]."""
    on: bool = False
    """Switch it on (100 % of the time)."""
    mode: str = "a"
    """Which mode."""
    sizes: tuple[int, ...] = (1, 2)
    """Sizes, comma separated."""
    inner: Inner = field(default_factory=Inner)
    """Nested settings."""


def parse(argv):
    parser = argparse.ArgumentParser()
    add_config_args(parser, Outer, "cfg")
    return config_from_args(Outer, parser.parse_args(argv), "cfg"), parser


def test_config_overrides_from_the_command_line():
    cfg, _ = parse(
        ["--cfg.rate", "0.25", "--cfg.on", "true", "--cfg.sizes", "4,5,6", "--cfg.inner.depth", "7"]
    )
    assert cfg == Outer(rate=0.25, on=True, sizes=(4, 5, 6), inner=Inner(depth=7))
    assert parse([])[0] == Outer()  # nothing given: the dataclass defaults


def test_field_docstrings_become_help_and_bad_values_are_rejected(capsys):
    assert field_docs(Outer)["rate"] == "A rate in [0, 1]."
    _, parser = parse([])
    assert "Switch it on (100 % of the time)." in parser.format_help()
    with pytest.raises(SystemExit):
        parse(["--cfg.on", "maybe"])
    assert "expected a boolean" in capsys.readouterr().err


def test_planner_config_round_trips_and_literals_are_choices(capsys):
    cfg = PlannerConfig(n_candidates=3, selector="action")
    assert from_dict(PlannerConfig, to_dict(cfg)) == cfg
    parser = argparse.ArgumentParser()
    add_config_args(parser, PlannerConfig, "planner")
    args = parser.parse_args(
        ["--planner.surprisal.mode", "replay", "--planner.predictor.warmup", "4"]
    )
    built = config_from_args(PlannerConfig, args, "planner")
    assert built.surprisal.mode == "replay" and built.predictor.warmup == 4
    with pytest.raises(SystemExit):
        parser.parse_args(["--planner.selector", "best"])
    with pytest.raises(ValueError, match="unknown PlannerConfig fields"):
        from_dict(PlannerConfig, {"n": 3})


@dataclass(frozen=True)
class Grown:
    old: int = 1
    """There from the start."""
    added: str | None = field(default=None, metadata=LATER)
    """Added later."""
    inner: Outer = field(default_factory=Outer)
    """Nested settings."""


def test_stored_dict_leaves_out_later_fields_at_their_default():
    assert stored_dict(Grown()) == {"old": 1, "inner": to_dict(Outer())}
    assert stored_dict(Grown(added="x"))["added"] == "x"
    # the new planner settings: a planner at its defaults is stored as it was before them
    stored = stored_dict(PlannerConfig())
    assert not {"progress_head", "progress_weight", "coherence_actions"} & set(stored)
    assert stored_dict(PlannerConfig(coherence_actions=4))["coherence_actions"] == 4
    assert from_dict(PlannerConfig, stored) == PlannerConfig()
    parser = argparse.ArgumentParser()
    add_config_args(parser, PlannerConfig, "planner")
    args = parser.parse_args(["--planner.progress_head", "h.safetensors"])
    assert config_from_args(PlannerConfig, args, "planner").progress_head == "h.safetensors"


def test_version_and_python_dash_m(capsys) -> None:
    import wcd
    from wcd.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"wcd {wcd.__version__}"
    done = subprocess.run(
        [sys.executable, "-m", "wcd", "--version"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and done.stdout.strip() == f"wcd {wcd.__version__}"


@dataclass(frozen=True)
class Verb:
    root: str = field(metadata=POSITIONAL)
    """A folder."""
    out: str | None = None
    """Where to."""
    no_progress: bool = False
    """No bar."""
    cfg: Outer = field(default_factory=Outer)
    """Nested settings."""


@dataclass(frozen=True)
class Needs:
    data: str
    """Required."""


def test_a_verbs_own_fields_are_options_without_a_prefix() -> None:
    parser = argparse.ArgumentParser()
    add_config_args(parser, Verb)
    argv = normalize_options(["r", "--no-progress", "--cfg.inner.depth", "2", "--out=x-y"])
    assert argv == ["r", "--no_progress", "--cfg.inner.depth", "2", "--out=x-y"]
    built = config_from_args(Verb, parser.parse_args(argv))
    assert built == Verb(root="r", out="x-y", no_progress=True, cfg=Outer(inner=Inner(2)))
    args = parser.parse_args(["r", "--no_progress", "false", "--out", "None"])
    assert config_from_args(Verb, args) == Verb(root="r")
    needs = argparse.ArgumentParser()
    add_config_args(needs, Needs)
    assert "--data STR" in needs.format_help() and "[required]" in needs.format_help()
    with pytest.raises(SystemExit):
        needs.parse_args([])
    assert config_from_args(Needs, needs.parse_args(["--data", "d"])) == Needs("d")


def test_help_shows_the_defaults_a_parent_config_gives_its_nested_config(capsys) -> None:
    @dataclass(frozen=True)
    class Serving:
        planner: PlannerConfig = field(
            default_factory=lambda: PlannerConfig(predictor_update="deferred", n_candidates=3)
        )
        """The planner."""

    parser = argparse.ArgumentParser()
    add_config_args(parser, Serving)
    text = " ".join(parser.format_help().split())
    assert "[default: deferred]" in text and "[default: inline]" not in text
    assert config_from_args(Serving, parser.parse_args([])).planner.n_candidates == 3
