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

from wcd.base import atomic
from wcd.base.atomic import (
    atomic_create_folder,
    atomic_open,
    atomic_write,
    atomic_write_folder,
    atomic_write_json,
    atomic_write_with,
    remove_stale_temporaries,
)


def _tree(folder: Path) -> dict[str, bytes]:
    """Relative path -> content of every file under `folder`."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _old_folder(path: Path) -> dict[str, bytes]:
    path.mkdir()
    (path / "a.bin").write_bytes(b"old a")
    (path / "b.bin").write_bytes(b"old b" * 1000)
    (path / "sub").mkdir()
    (path / "sub" / "c.txt").write_text("old c")
    return _tree(path)


@pytest.fixture(params=["exchange", "two renames"])
def swap(request, monkeypatch) -> str:
    """Run folder tests with the atomic exchange and with the two-rename fallback."""
    if request.param == "two renames":
        monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    return request.param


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
    with atomic_open(tmp_path / "w.txt", "w") as fh:
        fh.write("via a file object")
    with atomic_open(tmp_path / "wb.bin") as fh:
        fh.write(b"binary")
    assert (tmp_path / "w.txt").read_text() == "via a file object"
    assert (tmp_path / "wb.bin").read_bytes() == b"binary"
    atomic_write_with(tmp_path / "cb.bin", lambda tmp: tmp.write_bytes(b"callback"))
    assert (tmp_path / "cb.bin").read_bytes() == b"callback"
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["cb.bin", "new", "o.json", "t.txt", "w.txt", "wb.bin"]  # no temporaries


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

    def via_open(path: Path) -> None:
        with atomic_open(path) as fh:
            fh.write(b"half")
            raise RuntimeError("boom")

    return [via_callback, via_open]


@pytest.mark.parametrize("write", _failing_file_writers(), ids=["callback", "open"])
@pytest.mark.parametrize("existed", [True, False])
def test_an_exception_leaves_the_old_file_and_no_temporary(tmp_path, write, existed) -> None:
    path = tmp_path / "f.bin"
    if existed:
        path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        write(path)
    assert path.read_bytes() == b"old" if existed else not path.exists()
    assert [p.name for p in tmp_path.iterdir()] == (["f.bin"] if existed else [])


def test_an_exception_leaves_the_old_folder_and_no_temporary(tmp_path: Path, swap: str) -> None:
    old = _old_folder(tmp_path / "ck")

    def writer(folder: Path) -> None:
        (folder / "a.bin").write_bytes(b"new a")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        atomic_write_folder(tmp_path / "ck", writer)
    assert _tree(tmp_path / "ck") == old
    assert [p.name for p in tmp_path.iterdir()] == ["ck"]


# ---------------------------------------------------------------------------------- folders
def test_the_folder_form_swaps_the_whole_folder(tmp_path: Path, swap: str) -> None:
    target = tmp_path / "ck"

    def first(folder: Path) -> None:
        (folder / "model.bin").write_bytes(b"v1")
        (folder / "config.json").write_text("{}")

    atomic_write_folder(target, first)
    assert _tree(target) == {"model.bin": b"v1", "config.json": b"{}"}

    def second(folder: Path) -> None:
        (folder / "model.bin").write_bytes(b"v2")

    atomic_write_folder(target, second)
    assert _tree(target) == {"model.bin": b"v2"}  # nothing of the old version survives
    assert [p.name for p in tmp_path.iterdir()] == ["ck"]


def test_the_folder_form_can_keep_the_other_entries(tmp_path: Path, swap: str) -> None:
    target = tmp_path / "run"
    old = _old_folder(target)
    log = (target / "log.jsonl").open("a")
    log.write("line 1\n")
    log.flush()
    atomic_write_folder(
        target, lambda f: (f / "a.bin").write_bytes(b"new a"), keep_other_entries=True
    )
    assert _tree(target) == {**old, "a.bin": b"new a", "log.jsonl": b"line 1\n"}
    # carried over as a hard link: a handle opened before the swap writes into the new folder
    log.write("line 2\n")
    log.close()
    assert (target / "log.jsonl").read_text() == "line 1\nline 2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_the_working_folder_follows_the_swap(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "ck"
    _old_folder(target)
    monkeypatch.chdir(target)
    atomic_write_folder(target, lambda f: (f / "new.bin").write_bytes(b"n"))
    assert sorted(os.listdir(".")) == ["new.bin"]


def test_the_exchange_is_used_where_the_system_has_it(tmp_path: Path) -> None:
    if atomic._renameat2() is None:
        pytest.skip("no renameat2 here")
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("in a")
    assert atomic._exchange(a, b)
    assert (b / "x").read_text() == "in a" and not (a / "x").exists()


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
    from wcd.base.atomic import atomic_create_folder, atomic_write_folder, atomic_write_with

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
    elif form == "new folder":
        atomic_create_folder(target, slow_folder)
    else:
        atomic_write_folder(target, slow_folder)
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


@pytest.mark.parametrize("existed", [True, False])
def test_a_writer_killed_mid_write_leaves_the_old_folder(tmp_path: Path, existed: bool) -> None:
    target = tmp_path / "ck"
    old = _old_folder(target) if existed else None
    pid = _kill_mid_write("folder", target)
    if existed:
        assert _tree(target) == old
    else:
        assert not target.exists()
    (debris,) = [p for p in tmp_path.iterdir() if p.name.startswith(".ck.")]
    assert debris.name.startswith(f".ck.{pid}.") and (debris / "a.bin").exists()
    decoys = _decoys(tmp_path)
    assert remove_stale_temporaries(tmp_path) == [debris]
    assert {p.name for p in tmp_path.iterdir()} == decoys | ({"ck"} if existed else set())


DIES_BETWEEN_RENAMES = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    import wcd.base.atomic as atomic

    atomic._exchange = lambda a, b: False  # the two-rename fallback
    rename = os.rename

    def rename_then_die(src, dst):
        rename(src, dst)
        if str(dst).endswith(".old"):  # the old version is aside, the new one not yet in
            os.kill(os.getpid(), signal.SIGKILL)

    os.rename = rename_then_die
    atomic.atomic_write_folder(sys.argv[1], lambda f: (f / "a.bin").write_bytes(b"new a"))
    """
)


def test_a_swap_that_dies_between_its_renames_is_repaired(tmp_path: Path) -> None:
    target = tmp_path / "ck"
    old = _old_folder(target)
    proc = subprocess.run(
        [sys.executable, "-c", DIES_BETWEEN_RENAMES, str(target)], capture_output=True, text=True
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not target.exists()
    kinds = sorted(p.name.rsplit(".", 1)[1] for p in tmp_path.iterdir())
    assert kinds == ["old", "tmp"]
    (new,) = tmp_path.glob(".ck.*.tmp")
    assert remove_stale_temporaries(tmp_path) == [new]
    assert _tree(target) == old
    assert [p.name for p in tmp_path.iterdir()] == ["ck"]


def test_a_new_folder_whose_writer_is_killed_is_absent_and_its_debris_removed(tmp_path) -> None:
    target = tmp_path / "ck"
    pid = _kill_mid_write("new folder", target)
    assert not target.exists()
    (debris,) = tmp_path.iterdir()
    assert debris.name.startswith(f".ck.{pid}.") and (debris / "a.bin").exists()
    decoys = _decoys(tmp_path)
    assert remove_stale_temporaries(tmp_path) == [debris]
    assert {p.name for p in tmp_path.iterdir()} == decoys
