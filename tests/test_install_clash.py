"""The built wheel, installed as a user would, beside packages that clash with the
repository's top-level folders.

The project's wheel is built from a copy of the source (non-editable), and a throwaway
wheel of another distribution installs top-level ``agents`` and ``baselines`` packages
whose ``__init__`` raises ImportError (as openai-agents' does without ``openai``). Each
goes into a fresh venv whose dependencies are this interpreter's installed packages,
seen through a folder of links (nothing is downloaded; this checkout's own
``sync_env`` is left out, so the venv imports only the wheel's).

- beside the clashing distribution, then after uninstalling it: an env step, a
  scripted law, ``gym.make`` of the Gymnasium id and ``sync-env simulate`` work, and
  the uninstall removes no file of the wheel;
- with only the wheel's declared dependencies (no extra): ``sync-env --help`` and every
  ``sync-env CMD --help`` exit 0.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import json
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from sync_env.baselines.cli import SUBCOMMANDS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DISTRIBUTION = "lagrangian-sync-env"
FAKE = "clashing-agents"  # the throwaway distribution
# what the wheel is built from; the rest of the checkout (tests, docs, venvs) is not packaged
SOURCE_IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "docs", "tests", "build", "dist", "results", "runs", "__pycache__", "*.egg-info", ".*"
)
# never linked into a fresh venv: this checkout's own install, and .pth files (a venv's own)
OWN = ("sync_env", "lagrangian_sync_env", "__editable__", "agents", "baselines")


def _pip(*args: str) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"pip {' '.join(args)}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _can_build_offline() -> bool:
    """Whether this environment has the build backend pyproject's [build-system] requires
    (then no isolated build environment is downloaded)."""
    for text in tomllib.loads((REPO / "pyproject.toml").read_text())["build-system"]["requires"]:
        req = Requirement(text)
        try:
            if not req.specifier.contains(importlib.metadata.version(req.name), prereleases=True):
                return False
        except importlib.metadata.PackageNotFoundError:
            return False
    return True


def _record_line(name: str, data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def build_fake_wheel(folder: Path) -> Path:
    """A wheel of FAKE 0.1 with top-level ``agents`` and ``baselines`` packages that
    raise ImportError on import, written by hand (no build backend involved)."""
    info = "clashing_agents-0.1.dist-info"
    raising = b"raise ImportError(\"clashing-agents needs the package 'openai' (not installed)\")\n"
    files = {
        "agents/__init__.py": raising,
        "agents/run.py": b"",
        "baselines/__init__.py": raising,
        f"{info}/METADATA": b"Metadata-Version: 2.1\nName: clashing-agents\nVersion: 0.1\n",
        f"{info}/WHEEL": b"Wheel-Version: 1.0\nGenerator: hand\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
        f"{info}/top_level.txt": b"agents\nbaselines\n",
    }
    record = [_record_line(name, data) for name, data in files.items()] + [f"{info}/RECORD,,"]
    path = folder / "clashing_agents-0.1-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
        zf.writestr(f"{info}/RECORD", "\n".join(record) + "\n")
    return path


@pytest.fixture(scope="module")
def wheels(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"project": the project's wheel, "fake": the clashing distribution's}."""
    root = tmp_path_factory.mktemp("wheels")
    source = root / "source"
    shutil.copytree(REPO, source, ignore=SOURCE_IGNORE)
    isolation = ["--no-build-isolation"] if _can_build_offline() else []
    _pip("wheel", "--no-deps", "--no-cache-dir", *isolation, "-w", str(root), str(source))
    (project,) = root.glob("lagrangian_sync_env-*.whl")
    return {"project": project, "fake": build_fake_wheel(root)}


# ----------------------------------------------------------------------------- fresh venvs


def _site_dirs() -> list[Path]:
    """This interpreter's site-packages folders (a worktree's venv may add another venv's)."""
    return [Path(p) for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()]


def _link_all(farm: Path) -> None:
    """Every installed distribution except this checkout's own install."""
    for site in _site_dirs():
        for entry in site.iterdir():
            if entry.name.startswith(OWN) or entry.suffix == ".pth" or (farm / entry.name).exists():
                continue
            (farm / entry.name).symlink_to(entry)


def _requirement_closure(requirements: Iterable[str]) -> list[importlib.metadata.Distribution]:
    """The installed distributions that ``requirements`` need, transitively, no extra."""
    todo, found = list(requirements), {}
    while todo:
        req = Requirement(todo.pop())
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        key = canonicalize_name(req.name)
        if key not in found:
            found[key] = importlib.metadata.distribution(req.name)
            todo += found[key].requires or []
    return list(found.values())


def _link_dependencies_of(wheel: Path, farm: Path) -> list[str]:
    """Only the distributions the wheel's metadata requires; returns their names."""
    with zipfile.ZipFile(wheel) as zf:
        (meta,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        metadata = zf.read(meta).decode()
    requires = [
        line.split(":", 1)[1].strip() for line in metadata.splitlines() if line.startswith("Requires-Dist:")
    ]
    dists = _requirement_closure(requires)
    for dist in dists:
        tops = {Path(str(f)).parts[0] for f in dist.files or () if not str(f).startswith("..")}
        for top in tops:
            target = Path(dist.locate_file(top))
            if target.exists() and not (farm / top).exists():
                (farm / top).symlink_to(target)
    return sorted(canonicalize_name(d.metadata["Name"]) for d in dists)


def make_venv(folder: Path, link: str, wheel: Path) -> Path:
    """A venv without pip (this interpreter's pip installs into it with ``--python``),
    whose .pth adds a folder of links to installed packages: ``link`` "all" or "deps"
    (the wheel's dependencies only). Returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True, timeout=120)
    python = folder / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(python), "-I", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    farm = folder / "linked-packages"
    farm.mkdir()
    if link == "all":
        _link_all(farm)
    else:
        _link_dependencies_of(wheel, farm)
    (site / "linked_packages.pth").write_text(f"{farm}\n")
    return python


def venv_pip(python: Path, *args: str) -> subprocess.CompletedProcess[str]:
    # --no-index: the wheel's dependencies must be met by what is linked, nothing is fetched
    return _pip("--python", str(python), "--disable-pip-version-check", *args)


CHECKS = """
import json, sys
import gymnasium as gym
import numpy as np
import sync_env
from sync_env.agents import make_controller

env = sync_env.parallel_env("rl")
obs, _ = env.reset(seed=0)
law = make_controller("backstepping", env.agent_specs.values())
obs, rewards, *_ = env.step(law.act(obs))
single = gym.make(sync_env.GYMNASIUM_ID, law="backstepping", max_cycles=5)
single.reset(seed=0)
_, reward, *_ = single.step(np.full(2, 0.1, dtype=np.float32))
try:
    import agents
    clash = "imported"
except ImportError as exc:
    clash = type(exc).__name__ + ": " + str(exc)
import sync_env.agents, sync_env.baselines
print(json.dumps({
    "files": [sync_env.__file__, sync_env.agents.__file__, sync_env.baselines.__file__],
    "rewards": [float(r) for r in rewards.values()] + [float(reward)],
    "clash": clash,
}))
"""


def run_checks(python: Path, cwd: Path) -> dict:
    """The env, a law and the Gymnasium id in the venv, then ``sync-env simulate``.
    (Every interpreter here runs isolated, ``-I``: the current folder, which may be this
    checkout with its sync_env and egg-info, is not on its path.)"""
    proc = subprocess.run(
        [str(python), "-I", "-c", CHECKS], capture_output=True, text=True, cwd=cwd, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.splitlines()[-1])
    sim = subprocess.run(
        [
            str(python.parent / "sync-env"),
            "simulate",
            "--scenario",
            "rl",
            "--horizon",
            "0.5",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )
    assert sim.returncode == 0, sim.stderr
    assert sim.stdout.startswith("backstepping on 'rl': 1 env(s), 0.5 s"), sim.stdout
    return result


def wheel_files(python: Path) -> Iterator[Path]:
    """Every file the project's installed RECORD lists (dist-info included)."""
    code = (
        "import importlib.metadata as m; d = m.distribution('lagrangian-sync-env');"
        "print('\\n'.join(str(d.locate_file(f)) for f in d.files))"
    )
    out = subprocess.run([str(python), "-I", "-c", code], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        if not line.endswith(".pyc"):
            yield Path(line)


def test_the_wheel_installs_no_top_level_package(wheels: dict[str, Path]) -> None:
    with zipfile.ZipFile(wheels["project"]) as zf:
        tops = {name.split("/")[0] for name in zf.namelist()}
        entry_points = zf.read(next(n for n in zf.namelist() if n.endswith("entry_points.txt"))).decode()
        names = set(zf.namelist())
    assert {t for t in tops if not t.endswith(".dist-info")} == {"sync_env"}
    # the package data: BenchMARL's task configs and the benchmark suites
    assert {"sync_env/fronts/conf/task/sync_env/rl.yaml", "sync_env/baselines/suites/default.toml"} <= names
    # every module of the checkout, at its installed place (a package left out of
    # pyproject's list would be missing)
    installed_as = {"sync_env": "sync_env", "agents": "sync_env/agents", "baselines": "sync_env/baselines"}
    modules = {
        f"{installed_as[folder]}/{path.relative_to(REPO / folder).as_posix()}"
        for folder in installed_as
        for path in (REPO / folder).rglob("*.py")
    }
    assert sorted(modules - names) == []
    assert "sync-env = sync_env.baselines.cli:main" in entry_points


def test_beside_a_clashing_agents_and_baselines_and_after_it_is_uninstalled(
    wheels: dict[str, Path], tmp_path: Path
) -> None:
    python = make_venv(tmp_path / "venv", "all", wheels["project"])
    venv_pip(python, "install", "--no-index", str(wheels["fake"]), str(wheels["project"]))
    venv = str(tmp_path / "venv")
    work = tmp_path / "work"  # not the checkout: its folders must not be importable
    work.mkdir()

    beside = run_checks(python, work)
    assert all(f.startswith(venv) for f in beside["files"]), beside["files"]  # the wheel, not a checkout
    assert beside["clash"].startswith("ImportError: clashing-agents needs"), beside  # the fake is there
    assert all(-1.0 <= r <= 0.0 for r in beside["rewards"])

    files = list(wheel_files(python))
    assert len(files) > 50 and all(f.is_file() for f in files)
    venv_pip(python, "uninstall", "--yes", FAKE)
    assert [f for f in files if not f.is_file()] == []  # uninstalling it took nothing of ours

    after = run_checks(python, work)
    assert after["clash"] == "ModuleNotFoundError: No module named 'agents'"
    assert after["files"] == beside["files"] and after["rewards"] == beside["rewards"]


def test_every_help_works_with_only_the_declared_dependencies(
    wheels: dict[str, Path], tmp_path: Path
) -> None:
    python = make_venv(tmp_path / "venv", "deps", wheels["project"])
    venv_pip(python, "install", "--no-index", str(wheels["project"]))  # fails if a dependency is missing
    # none of the extras' packages is importable
    probe = "import importlib.util as u; print([m for m in ('torch','matplotlib','tqdm') if u.find_spec(m)])"
    found = subprocess.run(
        [str(python), "-I", "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    assert found.strip() == "[]"
    script = str(python.parent / "sync-env")
    for argv in (["--help"], *([name, "--help"] for name in SUBCOMMANDS)):
        proc = subprocess.run([script, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert proc.returncode == 0 and proc.stdout.startswith("usage: sync-env"), (argv, proc.stderr)
