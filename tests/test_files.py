"""Atomic writes: never half a file, never a leftover temporary, the usual file mode."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from baselines import reproduce
from sync_env.files import umask_mode, write_atomic


def _mode(path: Path) -> int:
    return path.stat().st_mode & 0o777


@pytest.mark.parametrize("data", ["text ✓", b"\x00bytes", lambda f: f.write(b"from a writer")])
def test_write_atomic_writes_with_the_umask_mode(tmp_path: Path, data) -> None:  # type: ignore[no-untyped-def]
    path = write_atomic(tmp_path / "sub" / "file.bin", data)
    assert path.exists() and _mode(path) == umask_mode() == 0o666 & ~_umask()
    assert sorted(p.name for p in path.parent.iterdir()) == ["file.bin"]


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    write_atomic(path, "old")

    def broken(f) -> None:  # type: ignore[no-untyped-def]
        f.write(b"half of the new")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, broken)
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_reproduce_output_has_the_usual_modes(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    argv = ["--horizon", "0.05", "--cases", "pd", "--no-figures", "--no-progress", "--out", str(out)]
    assert reproduce.main(argv) == 0
    assert _mode(out) == umask_mode(directory=True)
    assert {_mode(p) for p in out.iterdir()} == {umask_mode()}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
