"""The ``robo-abc`` command line: one entry point, subcommands registered by module.

Every command module exposes ``register(subparsers)`` and keeps its top-level
imports light (argparse only), so ``robo-abc --help`` starts fast; heavy
imports (torch, pybullet, prefect) happen inside the command handlers.
Handlers return an exit code; a :class:`~abc_memory.errors.UserError` becomes a
one-line message on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from abc_memory import __version__
from abc_memory.errors import UserError

# Modules that add subcommands, in the order they appear in --help.
COMMAND_MODULES = [
    "abc_memory.synth.cli",  # synth clips|scenes|preview
    "abc_memory.build_cli",  # build, inspect
    "abc_memory.store.cli",  # sql, stats, check, compact
    "runtime.query_cli",  # query
    "runtime.correspondence.cli",  # correspond
    "runtime.correspondence.dift_cache",  # dift-cache warm|info
    "runtime.eval.cli",  # eval affordance
    "runtime.grasp.cli",  # grasp
    "runtime.api.cli",  # serve
    "flows.cli",  # flows run|add-category|serve
    "robo_abc.config_cli",  # config defaults|show
    "robo_abc.demo",  # demo
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robo-abc",
        description="Robo-ABC affordance memory: build it from egocentric video, inspect it with SQL, "
        "and query it for where a robot should grasp a new object.",
    )
    parser.add_argument("--version", action="version", version=f"robo-abc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a component not installed in this checkout
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"robo-abc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robo-abc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
