"""Bad arguments and corrupt folders give one clear line, not a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wcd.cli import main
from wcd.data import DatasetError, DemoDataset


def _collect(root: Path, *extra: str) -> list[str]:
    return ["collect", "--root", str(root), "--workers", "0", "--no-progress", *extra]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--collect.tasks", "mt11"), "unknown Meta-World task 'mt11'"),
        (("--collect.tasks", "reach,pick-plcae"), "unknown Meta-World task 'pick-plcae'"),
        (("--collect.env.camera", "front"), "unknown camera 'front'"),
        (("--collect.hard_fraction", "1.5"), "hard_fraction must be in [0, 1]"),
        (("--collect.hard_fraction", "-0.1"), "hard_fraction must be in [0, 1]"),
        (("--collect.episodes", "0"), "episodes must be at least 1"),
    ],
)
def test_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: tuple[str, ...], message: str
) -> None:
    assert main(_collect(tmp_path / "ds", *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("wcd collect: error: ") and message in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "ds").exists()


@pytest.mark.integration
def test_corrupt_dataset_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("not a dataset")
    assert main(_collect(stranger)) == 2
    assert "not a WCD dataset folder" in capsys.readouterr().err

    root = tmp_path / "ds"
    args = _collect(root, "--collect.tasks", "reach", "--collect.episodes", "1")
    assert main(args) == 0
    capsys.readouterr()
    # another config into the same folder
    assert main([*args, "--collect.seed", "9"]) == 2
    assert "different config (fields differ: seed)" in capsys.readouterr().err
    # a damaged info.json
    (root / "meta" / "info.json").write_text("{ truncated")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "info.json is not valid JSON" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(DatasetError, match="not valid JSON"):
        DemoDataset(root)


@pytest.mark.integration
def test_reader_errors(tmp_path: Path, tiny_dataset: Path) -> None:
    with pytest.raises(DatasetError, match="is missing"):
        DemoDataset(tmp_path)
    with pytest.raises(DatasetError, match="not a folder"):
        DemoDataset(tmp_path / "nowhere")
    info = json.loads((tiny_dataset / "meta" / "info.json").read_text())
    bad = tmp_path / "old"
    (bad / "meta").mkdir(parents=True)
    (bad / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(DatasetError, match=r"codebase_version 'v2\.1'"):
        DemoDataset(bad)
    with pytest.raises(IndexError):
        DemoDataset(tiny_dataset).episode(99)
