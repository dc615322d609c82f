"""``servo-rt`` entry point.

Subcommands are found by module name, like python-can's interfaces: every
module ``servo_rt.cli.cmd_<name>`` defines ``register(subparsers)``, which adds
its parser and sets ``func`` (``func(args) -> int``, the exit status).

Errors (docs/configuration.md, "Errors"): every subcommand checks its arguments and files
before it does any work (servo_rt.inputs). An :class:`~servo_rt.errors.InputError` -- also
a bad option, which argparse reports -- becomes ONE line on stderr,
``servo-rt <command>: error: <what>``, and exit status 2; nothing is written. A closed
standard output (``servo-rt plan x.csv | head -1``) ends quietly with status 141 (128 +
SIGPIPE, what the shell reports for a program that a broken pipe stops).
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

from servo_rt.errors import InputError, ServoRtError

EXIT_INPUT = 2
EXIT_BROKEN_PIPE = 128 + 13     # 128 + SIGPIPE


class UsageError(InputError):
    """A bad command line as argparse found it; ``prog`` is the (sub)command."""

    def __init__(self, prog: str, message: str) -> None:
        self.prog = prog
        super().__init__(message)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: the message and a pointer to --help, no usage block."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, f"{message} (see {self.prog} --help)")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``only`` (a command name) when it is one: each
    ``cmd_<name>`` module imports what its command needs, so ``servo-rt ctl`` starts without
    numpy, python-can or the C core (scripts call it in loops; an emulated VM took minutes)."""
    parser = Parser(
        prog="servo-rt",
        description="Real-time servo-loop runtime for flexible-joint robots.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    from servo_rt import cli

    names = sorted(m.name for m in pkgutil.iter_modules(cli.__path__)
                   if m.name.startswith("cmd_"))
    if only is not None and f"cmd_{only}" in names:
        names = [f"cmd_{only}"]
    for name in names:
        importlib.import_module(f"servo_rt.cli.{name}").register(sub)
    return parser


def _error(prog: str, message: object, status: int = EXIT_INPUT) -> int:
    text = " ".join(str(message).split())   # one line, whatever the message holds
    print(f"{prog}: error: {text}", file=sys.stderr)
    return status


def _quiet_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so that the exit flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_in[0] if args_in and not args_in[0].startswith("-") else None)
    prog = "servo-rt"
    try:
        args = parser.parse_args(args_in)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_INPUT
        prog = f"servo-rt {args.command}"
        rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except UsageError as exc:
        return _error(exc.prog, exc)
    except InputError as exc:
        return _error(prog, exc)
    except ServoRtError as exc:         # a run that failed, not bad input: status 1
        return _error(prog, exc, 1)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except MemoryError:
        return _error(prog, "out of memory (a larger --dt or a shorter --duration?)")
    except OSError as exc:
        if exc.filename is None:
            raise
        return _error(prog, f"{exc.filename}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
