"""Progress bars for the commands: tqdm when it is installed and wanted, otherwise a
bar that counts silently. A missing tqdm never fails a run: the command says once that
it runs without a bar (:func:`wanted`)."""

from __future__ import annotations

import sys
from typing import Any

from sync_env.extras import install_hint, is_installed


def wanted(prog: str, asked: bool) -> bool:
    """Whether a command shows a bar: ``asked`` (no ``--no-progress``) and tqdm installed;
    asked without tqdm prints one note on stderr and runs without."""
    if asked and not is_installed("tqdm"):
        print(
            f"{prog}: no progress bar (tqdm is not installed: {install_hint('plot')} or pip install tqdm)",
            file=sys.stderr,
        )
        return False
    return asked


class NullBar:
    """tqdm's interface as the commands use it, drawing nothing."""

    def __init__(self, initial: int = 0) -> None:
        self.n = initial

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        pass

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass


def bar(enabled: bool, **tqdm_kwargs: Any) -> Any:
    """A tqdm bar with these arguments if ``enabled`` (tqdm must then be installed: see
    :func:`wanted`), else a :class:`NullBar` (tqdm not imported)."""
    if not enabled:
        return NullBar(int(tqdm_kwargs.get("initial", 0)))
    from tqdm.auto import tqdm

    return tqdm(**tqdm_kwargs)
