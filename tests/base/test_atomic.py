"""Atomic writes: round trips, failures that leave the old content, and writers killed mid-write."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wcd.base.atomic import (
    atomic_create_folder,
    atomic_write,
    atomic_write_json,
    atomic_write_with,
    remove_stale_temporaries,
)


def _tree(folder: Path) -> dict[str, bytes]:
    """Relative path -> content of every file under `folder`."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------------- round trips
def test_bytes_text_and_json_round_trip(tmp_path: Path) -> None:
    atomic_write(tmp_path / "new" / "deeper" / "b.bin", b"\x00\xffbytes")
    assert (tmp_path / "new" / "deeper" / "b.bin").read_bytes() == b"\x00\xffbytes"
    atomic_write(tmp_path / "t.txt", "text é ✓")
    atomic_write(tmp_path / "t.txt", "replaced é ✓")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "replaced é ✓"
    obj = {"a": [1, 2.5, None], "b": {"c": "d"}, "nan": math.nan}
    atomic_write_json(tmp_path / "o.json", obj)
    text = (tmp_path / "o.json").read_text()
    assert text.endswith("}\n") and '\n  "a"' in text  # indented, newline-terminated
    back = json.loads(text)
    assert math.isnan(back.pop("nan")) and back == {"a": [1, 2.5, None], "b": {"c": "d"}}
    atomic_write_with(tmp_path / "cb.bin", lambda tmp: tmp.write_bytes(b"callback"))
    assert (tmp_path / "cb.bin").read_bytes() == b"callback"
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["cb.bin", "new", "o.json", "t.txt"]  # no temporaries


def test_a_rewrite_keeps_permissions_and_follows_links(tmp_path: Path) -> None:
    real = tmp_path / "real.txt"
    real.write_text("old")
    real.chmod(0o600)
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    atomic_write(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    assert real.stat().st_mode & 0o777 == 0o600


# ---------------------------------------------------------------------------------- failures
def _failing_file_writers():
    def via_callback(path: Path) -> None:
        def writer(tmp: Path) -> None:
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")

        atomic_write_with(path, writer)

    def via_streaming_json(path: Path) -> None:
        def writer(tmp: Path) -> None:  # json.dump writes part of the file, then fails
            with open(tmp, "w") as fh:
                json.dump({"a": "x" * 100_000, "b": object()}, fh)

        atomic_write_with(path, writer)

    return [via_callback, via_streaming_json]


@pytest.mark.parametrize("write", _failing_file_writers(), ids=["callback", "streaming json"])
@pytest.mark.parametrize("existed", [True, False])
def test_an_exception_leaves_the_old_file_and_no_temporary(tmp_path, write, existed) -> None:
    path = tmp_path / "f.bin"
    if existed:
        path.write_bytes(b"old")
    with pytest.raises((RuntimeError, TypeError)):
        write(path)
    assert path.read_bytes() == b"old" if existed else not path.exists()
    assert [p.name for p in tmp_path.iterdir()] == (["f.bin"] if existed else [])


# ---------------------------------------------------------------------------------- folders
def test_a_new_folder_appears_whole_and_is_never_replaced(tmp_path: Path) -> None:
    target = tmp_path / "steps" / "000004"

    def write(folder: Path) -> None:
        (folder / "state.bin").write_bytes(b"tensors")
        (folder / "state.json").write_text("{}")

    atomic_create_folder(target, write)
    assert _tree(target) == {"state.bin": b"tensors", "state.json": b"{}"}
    with pytest.raises(FileExistsError):
        atomic_create_folder(target, lambda f: (f / "state.bin").write_bytes(b"other"))
    assert _tree(target) == {"state.bin": b"tensors", "state.json": b"{}"}
    assert os.listdir(tmp_path / "steps") == ["000004"]  # no temporaries


def test_a_new_folder_whose_writer_fails_is_not_created(tmp_path: Path) -> None:
    def writer(folder: Path) -> None:
        (folder / "a.bin").write_bytes(b"half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_create_folder(tmp_path / "ck", writer)
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------- killed writers
SLOW_WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from wcd.base.atomic import atomic_create_folder, atomic_write_with

    form, target = sys.argv[1], Path(sys.argv[2])

    def slow_file(path):
        with open(path, "wb") as fh:
            for i in range(1000):
                fh.write(b"new " * 16384)
                fh.flush()
                if i == 4:
                    print("started", flush=True)  # several chunks are on disk by now
                time.sleep(0.01)

    def slow_folder(folder):
        (folder / "a.bin").write_bytes(b"new a")
        slow_file(folder / "b.bin")

    if form == "file":
        atomic_write_with(target, slow_file)
    else:
        atomic_create_folder(target, slow_folder)
    """
)


def _kill_mid_write(form: str, target: Path) -> int:
    """Start a slow writer of `target`, SIGKILL it mid-write; returns its pid."""
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW_WRITER, form, str(target)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line == "started\n", proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    return proc.pid


def _decoys(folder: Path) -> set[str]:
    """Files a cleaner must leave alone: a live writer's temporary and look-alike names."""
    names = {f".other.bin.{os.getpid()}.0123abcd.tmp", ".other.bin.tmp", "notes.txt"}
    for name in names:
        (folder / name).write_text("keep")
    return names


@pytest.mark.parametrize("existed", [True, False])
def test_a_writer_killed_mid_write_leaves_the_old_file(tmp_path: Path, existed: bool) -> None:
    target = tmp_path / "big.bin"
    if existed:
        target.write_bytes(b"old content")
    pid = _kill_mid_write("file", target)
    if existed:
        assert target.read_bytes() == b"old content"
    else:
        assert not target.exists()
    (debris,) = [p for p in tmp_path.iterdir() if p.name.startswith(".big.bin.")]
    assert debris.name.startswith(f".big.bin.{pid}.") and debris.stat().st_size > 0
    decoys = _decoys(tmp_path)
    assert remove_stale_temporaries(tmp_path) == [debris]
    assert {p.name for p in tmp_path.iterdir()} == decoys | ({"big.bin"} if existed else set())


def test_a_new_folder_whose_writer_is_killed_is_absent_and_its_debris_removed(tmp_path) -> None:
    target = tmp_path / "ck"
    pid = _kill_mid_write("folder", target)
    assert not target.exists()
    (debris,) = tmp_path.iterdir()
    assert debris.name.startswith(f".ck.{pid}.") and (debris / "a.bin").exists()
    decoys = _decoys(tmp_path)
    assert remove_stale_temporaries(tmp_path) == [debris]
    assert {p.name for p in tmp_path.iterdir()} == decoys
