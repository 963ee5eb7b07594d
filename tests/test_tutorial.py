"""The tutorial notebook (docs/tutorial.ipynb) runs from top to bottom as committed."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "docs" / "tutorial.ipynb"


def test_the_notebook_is_committed_without_outputs() -> None:
    """Outputs would be results frozen at commit time; the site and the reader run it."""
    cells = json.loads(NOTEBOOK.read_text(encoding="utf-8"))["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    assert code and all(not c["outputs"] and c["execution_count"] is None for c in code)


@pytest.mark.slow
def test_the_tutorial_runs(tmp_path: Path) -> None:
    nbformat = pytest.importorskip("nbformat", reason="the notebook runner is not installed (the dev extra)")
    nbclient = pytest.importorskip("nbclient", reason="the notebook runner is not installed (the dev extra)")
    pytest.importorskip("ipykernel", reason="ipykernel is not installed (the dev extra)")
    pytest.importorskip("stable_baselines3", reason="the tutorial trains with stable-baselines3 (extra rl)")
    pytest.importorskip("matplotlib", reason="the tutorial plots with matplotlib (extra plot)")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on any error
    printed = "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs
    )
    law = re.search(r"backstepping \(gains='rl'\): max error after 5 s = (\S+) rad", printed)
    assert law is not None and float(law.group(1)) < 1e-3, printed  # the law tracks the leader
    assert "timesteps trained: 3072" in printed
    outputs = [out for cell in nb.cells for out in cell.get("outputs", [])]
    figures = [out for out in outputs if "image/png" in out.get("data", {})]
    assert len(figures) == 2
