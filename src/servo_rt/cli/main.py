"""``servo-rt`` entry point.

Subcommands are found by module name, like python-can's interfaces: every
module ``servo_rt.cli.cmd_<name>`` defines ``register(subparsers)``, which adds
its parser and sets ``func`` (``func(args) -> int``, the exit status).
An :class:`~servo_rt.errors.InputError` becomes one line on stderr and exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from servo_rt.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="servo-rt",
        description="Real-time servo-loop runtime for flexible-joint robots.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from servo_rt import cli

    for info in sorted(pkgutil.iter_modules(cli.__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            module = importlib.import_module(f"servo_rt.cli.{info.name}")
            module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"servo-rt {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
