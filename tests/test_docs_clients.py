"""The client snippets in docs/clients.md marked ``<!-- run -->`` run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "clients.md"
SNIPPETS = re.findall(r"<!-- run -->\n```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)


def test_the_page_has_the_snippets() -> None:
    assert len(SNIPPETS) == 4  # PettingZoo, Gymnasium, SB3, TorchRL


@pytest.mark.slow
@pytest.mark.parametrize("code", SNIPPETS, ids=["pettingzoo", "gymnasium", "sb3", "torchrl"])
def test_client_snippet_runs(code: str) -> None:
    if "torchrl" in code:
        pytest.importorskip("torchrl")
    exec(compile(code, str(DOC), "exec"), {})
