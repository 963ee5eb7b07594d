"""The optional dependencies (pyproject's extras): which extra installs a module, the pip
command that installs it, and a check to run before any work that needs one.

>>> install_hint("plot")
'pip install "lagrangian-sync-env[plot]"'
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence

DISTRIBUTION = "lagrangian-sync-env"
"""The name on the package index (``import sync_env`` is the import name)."""

EXTRA_OF: dict[str, str] = {
    "torch": "rl",
    "stable_baselines3": "rl",
    "tensorboard": "rl",
    "rich": "rl",
    "matplotlib": "plot",
    "tqdm": "plot",
    "moviepy": "video",
    "networkx": "networkx",
    "ray": "ray",
    "torchrl": "torchrl",
    "tensordict": "torchrl",
    "hydra": "torchrl",
    "benchmarl": "torchrl",
    "pinocchio": "urdf",
    "example_robot_data": "urdf",
}
"""Top-level module -> the extra that installs it."""


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the pip command."""


def install_hint(extra: str) -> str:
    """The pip command that installs an extra."""
    return f'pip install "{DISTRIBUTION}[{extra}]"'


def is_installed(module: str) -> bool:
    """Whether a top-level module can be imported, without importing it (cheap: no torch
    import to learn that torch is there)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken or half-removed installation counts as missing
        return False


def missing(modules: Sequence[str]) -> list[str]:
    """The modules of ``modules`` that are not installed, in order."""
    return [m for m in modules if not is_installed(m)]


def require(extra: str, modules: Sequence[str], what: str, alternative: str | None = None) -> None:
    """Raise :class:`MissingExtraError` if any of ``modules`` is missing.

    Args:
        extra: the extra that installs them, named in the message.
        modules: top-level module names.
        what: what needs them ("the figures", "training"): "matplotlib is needed for the figures".
        alternative: how to do without them, if there is a way ("pass --no-figures").
    """
    absent = missing(modules)
    if absent:
        instead = f" (or {alternative})" if alternative else ""
        names = " and ".join(absent)
        verb = "is" if len(absent) == 1 else "are"
        raise MissingExtraError(f"{names} {verb} needed for {what}: {install_hint(extra)}{instead}")
