"""Small shared machinery for the three console scripts.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``. Modules are imported lazily so that, e.g., ``ringrotor-gs``
never imports casadi. Errors derived from :class:`onboard.errors.RingRotorError`
become a one-line message on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Mapping, Sequence

from onboard.errors import RingRotorError

log = logging.getLogger(__name__)

# A subcommand table maps a name to "module:help" or, for nested groups, to another table.
CommandTable = Mapping[str, "str | CommandTable"]


def finite_float(text: str) -> float:
    """argparse type: a finite number (no nan, no inf)."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _build(parser: argparse.ArgumentParser, table: CommandTable, dest: str) -> None:
    sub = parser.add_subparsers(dest=dest, metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, entry in table.items():
        if isinstance(entry, str):
            module, _, help_ = entry.partition("|")
            p = sub.add_parser(name, help=help_ or None, description=help_ or None)
            p.set_defaults(_module=module)
            p._ringrotor_module = module  # type: ignore[attr-defined]
        else:
            p = sub.add_parser(name, help=f"{name} commands")
            _build(p, entry, dest + "_" + name)


def _attach_arguments(parser: argparse.ArgumentParser) -> None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for p in action.choices.values():
                module = getattr(p, "_ringrotor_module", None)
                if module is not None:
                    _lazy_arguments(p, module)
                else:
                    _attach_arguments(p)


def _lazy_arguments(p: argparse.ArgumentParser, module: str) -> None:
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:  # a subcommand whose module is missing must not break the others
        p.set_defaults(_import_error=str(exc))
        return
    mod.add_arguments(p)


def run_cli(prog: str, table: CommandTable, argv: Sequence[str] | None = None,
            role: str | None = None) -> int:
    """``role``: the package extra this program needs (onboard, gs, sim); a missing role is
    one line on stderr and exit code 2 (see onboard/roles.py)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if role is not None:
        from onboard.roles import RoleNotInstalled, require

        try:
            require(role, prog)
        except RoleNotInstalled as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
    parser = _Parser(prog=prog)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    _build(parser, table, "command")
    # Only import the module of the chosen subcommand: find it with a first, shallow parse.
    chosen = _select(parser, argv)
    if chosen is not None:
        _lazy_arguments(*chosen)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if getattr(args, "_import_error", None):
        print(f"{prog}: error: this command is unavailable: {args._import_error}", file=sys.stderr)
        return 2
    mod = importlib.import_module(args._module)
    try:
        return int(mod.run(args) or 0)
    except RingRotorError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _select(parser: argparse.ArgumentParser, argv: list[str]):
    """Walk the argv words through nested subparsers; return (parser, module) of the leaf."""
    current = parser
    for word in argv:
        if word.startswith("-"):
            continue
        sub = next((a for a in current._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or word not in sub.choices:
            break
        current = sub.choices[word]
        module = getattr(current, "_ringrotor_module", None)
        if module is not None:
            return current, module
    return None
