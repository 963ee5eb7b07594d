"""Griffe extension for the API reference: the package-dir mapping, and Sphinx roles.

``agents/`` and ``baselines/`` sit at the repository's top level but install as
``sync_env.agents`` and ``sync_env.baselines`` (pyproject's [tool.setuptools.package-dir]).
Griffe reads packages from their folders, so it finds ``sync_env`` without them; this
extension loads each mapped folder and attaches it under its installed name.

The docstrings are written for ``help()`` and Sphinx-style readers: cross-references as
Sphinx roles (``:class:`X```) become code spans, reStructuredText simple tables become
Markdown tables, and an Args entry that documents several parameters (``q, qd: ...``)
becomes one entry per parameter, as Griffe's Google-style parser expects.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import griffe
import tomllib

ROOT = Path(__file__).resolve().parents[2]
ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj|const):`~?([^`]+)`")
SECTION = re.compile(r"^(\s*)(Args|Arguments|Parameters|Attributes):\s*$")
SHARED_ENTRY = re.compile(r"^(\s+)(\w+(?:, \w+)+): (.*)$")


def package_dirs(pyproject: Path = ROOT / "pyproject.toml") -> dict[str, Path]:
    """{installed dotted name: folder} for the subpackages mapped away from their parent's folder."""
    mapping = tomllib.loads(pyproject.read_text(encoding="utf-8"))["tool"]["setuptools"]["package-dir"]
    return {name: ROOT / folder for name, folder in mapping.items() if "." in name}


def split_shared_entries(text: str) -> str:
    """Write an entry ``a, b: text`` of an Args or Attributes section as one entry per name.

    The docstrings document parameters that share a meaning together; Griffe's Google
    parser reads one name per entry (and warns that ``a, b`` is not a parameter)."""
    lines = text.splitlines()
    out: list[str] = []
    section_indent: int | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        indent = len(line) - len(line.lstrip())
        header = SECTION.match(line)
        if header:
            section_indent = len(header.group(1))
        elif line.strip() and section_indent is not None and indent <= section_indent:
            section_indent = None
        entry = SHARED_ENTRY.match(line) if section_indent is not None else None
        if entry is None:
            out.append(line)
            i += 1
            continue
        lead, names, first = entry.groups()
        body = [first]
        i += 1
        while i < len(lines) and (not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) > len(lead)):
            body.append(lines[i].strip())
            i += 1
        description = " ".join(part for part in body if part)
        out.extend(f"{lead}{name}: {description}" for name in names.split(", "))
    return "\n".join(out)


def simple_tables_to_markdown(text: str) -> str:
    """reStructuredText simple tables (blocks of non-blank lines opened by a rule of
    ``=`` runs) as Markdown tables. A header is the one row between a table's first
    two rules when a third closes it; a table without one takes the header of the
    table before it (the observation docstring's later tables continue its first)."""
    out: list[str] = []
    header: list[str] = []
    block: list[str] = []

    def is_rule(line: str) -> bool:
        return bool(line.strip()) and set(line.strip()) <= {"=", " "}

    def convert(lines: list[str]) -> list[str]:
        nonlocal header
        columns = [m.start() for m in re.finditer(r"=+", lines[0])]
        bounds = [*columns[1:], None]
        rules = [k for k, line in enumerate(lines) if is_rule(line)]
        cells = [
            [line[a:b].strip().replace("|", "\\|") for a, b in zip(columns, bounds, strict=True)]
            for line in lines
            if not is_rule(line)
        ]
        if len(rules) == 3 and rules[1] == 2:
            header, cells = cells[0], cells[1:]
        head = header if len(header) == len(columns) else [""] * len(columns)
        return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
            "| " + " | ".join(row) + " |" for row in cells
        ]

    for line in [*text.splitlines(), ""]:
        if block and not line.strip():
            out.extend(convert(block))
            block = []
        if block or is_rule(line):
            block.append(line)
        else:
            out.append(line)
    return "\n".join(out[:-1])


class SyncEnvLayout(griffe.Extension):
    """Attach ``sync_env.agents`` / ``sync_env.baselines`` and turn Sphinx roles into code spans."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        for dotted, folder in package_dirs().items():
            parent_name, _, name = dotted.rpartition(".")
            if parent_name != pkg.path or name in pkg.members:
                continue
            if not (folder / "__init__.py").is_file():
                raise griffe.LoadingError(f"{dotted} maps to {folder}, which has no __init__.py")
            module = loader.load(folder, submodules=True)
            # loaded under its folder's name; re-parent it at its installed path
            loader.modules_collection.del_member(module.name)
            pkg.set_member(name, module)

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            text = ROLE.sub(r"`\1`", obj.docstring.value)
            obj.docstring.value = simple_tables_to_markdown(split_shared_entries(text))
