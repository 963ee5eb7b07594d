"""Atomic writes: never half a file, never a leftover temporary, the usual file mode."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from sync_env.baselines import reproduce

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


def test_json_has_one_convention_for_nan_and_infinities() -> None:
    """Every command writes strict JSON: non-finite floats as strings float() reads back."""
    import json
    import math

    import numpy as np
    from sync_env.baselines.output import json_text

    text = json_text({"a": math.nan, "b": np.float64(math.inf), "c": [-math.inf, 1.5], "d": np.arange(2)})
    data = json.loads(text)
    assert data == {"a": "nan", "b": "inf", "c": ["-inf", 1.5], "d": [0, 1]}
    assert math.isnan(float(data["a"])) and float(data["c"][0]) == -math.inf


def test_a_results_folder_is_replaced_whole_and_a_figure_written_atomically(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure
    from sync_env.baselines.output import save_figure, write_folder

    out = tmp_path / "results"
    write_folder(out, {"a.txt": b"old"}, overwrite=False)
    write_folder(out, {"b.txt": b"new"}, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"] and _mode(out / "b.txt") == umask_mode()
    with pytest.raises(FileExistsError, match="appeared while running"):
        write_folder(out, {"c.txt": b"x"}, overwrite=False)
    path = save_figure(Figure(), out / "fig.png")
    assert path.read_bytes()[:4] == b"\x89PNG" and _mode(path) == umask_mode()
