"""The ``sync-env`` command: one subcommand per experiment, each in its own module.

Subcommand modules are imported only when chosen, so ``sync-env simulate`` never
imports torch and a missing optional dependency only affects its own subcommand. A
command imports no optional dependency before its arguments are parsed (``--help``
works on the core install) and checks the extras its run needs before it starts
(:func:`sync_env.extras.require`: one line naming the pip command).
"""

from __future__ import annotations

import importlib
import os
import stat
import sys
from collections.abc import Sequence

from sync_env.baselines.arguments import UsageError

from sync_env.extras import EXTRA_OF, MissingExtraError, install_hint

# name -> (module exposing main(argv) -> int, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("sync_env.baselines.simulate", "run one scenario with a controller and print error metrics"),
    "reproduce": (
        "sync_env.baselines.reproduce",
        "reproduce the paper's Section 4 simulation (figures + table)",
    ),
    "bench": ("sync_env.baselines.bench", "measure simulator speed (steps/s, overhead vs a bare RK4 kernel)"),
    "benchmark": ("sync_env.baselines.benchmark", "benchmark controllers across imperfect conditions"),
    "train": ("sync_env.baselines.train", "train an RL policy with stable-baselines3"),
    "evaluate": ("sync_env.baselines.evaluate", "evaluate scripted and learned policies on the same seeds"),
}


def _usage() -> str:
    lines = ["usage: sync-env <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    lines += ["", "Run 'sync-env <command> --help' for a command's options; --debug shows tracebacks."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run a subcommand. Exit codes: 0 done, 2 bad usage or an error the command reports
    (one line ``sync-env CMD: message``; ``--debug`` shows the traceback instead), 130
    interrupted; 1 when what it printed could not be written (a full disk, a closed pipe)."""
    try:
        code = _main(argv)
        _flush_stdout()
    except OSError as exc:
        if exc.errno is None or sys.stdout is None:
            raise
        _drop_stdout()
        print(f"sync-env: cannot write the output to standard output ({exc})", file=sys.stderr)
        return 1
    return code


def _flush_stdout() -> None:
    """Flush what the command printed, and sync it when stdout is a file: a full disk
    can report its error only then (at exit Python would ignore it and exit 0)."""
    if sys.stdout is None:
        return
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # a captured or replaced stdout
        return
    if stat.S_ISREG(os.fstat(fd).st_mode):
        os.fsync(fd)


def _drop_stdout() -> None:
    """After a failed write: point stdout at /dev/null, so the interpreter's own flush at
    exit does not fail a second time with a traceback."""
    try:
        sys.stdout = open(os.devnull, "w")  # lives until the process ends
    except OSError:
        sys.stdout = None  # type: ignore[assignment]


def _main(argv: Sequence[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    if not args:
        print(_usage(), file=sys.stderr)
        return 2
    if args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if args[0] == "--version":
        from sync_env import __version__

        print(f"sync-env {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"sync-env: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(SUBCOMMANDS[name][0])
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:  # a Ctrl-C that no command handles itself: one line, exit 130
        print(f"\nsync-env {name}: interrupted", file=sys.stderr)
        return 130
    except UsageError as exc:
        if debug:
            raise
        print(f"sync-env {name}: {exc}", file=sys.stderr)
        return 2
    except MissingExtraError as exc:  # a command's check before it starts work
        if debug:
            raise
        print(f"sync-env {name}: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # an import no check foresaw
        if debug:
            raise
        top = (exc.name or "").split(".")[0]
        extra = EXTRA_OF.get(top)
        hint = f": {install_hint(extra)}" if extra else ""
        print(f"sync-env {name}: needs the package {top!r}{hint}", file=sys.stderr)
        return 2
    except Exception as exc:  # one line, not a traceback, for any error a command raises
        if debug:
            raise
        print(f"sync-env {name}: {type(exc).__name__}: {exc} (--debug for the traceback)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
