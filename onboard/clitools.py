"""Small shared machinery for the three console scripts.

The subcommand registry (``COMMANDS`` in onboard/cli.py, sim/cli.py, groundstation/cli.py) maps
a verb to ONE entry format, ``"package.module:function|help"``, or, for a group of verbs
(``ringrotor-gs mission run``), to a nested table of such entries. One function per verb:

- ``function(args) -> int`` runs the verb (the exit code);
- its options come from ``add_arguments(parser)`` when the function is ``run`` (a module with one
  verb), else from ``add_<function>_arguments(parser)`` (a module with several verbs).

Modules are imported lazily (only the chosen verb's), so that, e.g., ``ringrotor-gs`` never
imports casadi. Errors derived from :class:`onboard.errors.RingRotorError` become a one-line
message on stderr and exit code 2. ``tests/gs/test_gs_interface.py`` resolves every entry.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from onboard.errors import RingRotorError

log = logging.getLogger(__name__)

# A subcommand table maps a verb to "module:function|help" or, for nested groups, to another table.
CommandTable = Mapping[str, "str | CommandTable"]


@dataclass(frozen=True)
class Verb:
    """One registry entry, parsed: ``module:function|help``."""

    name: str
    module: str
    function: str
    help: str = ""

    @classmethod
    def parse(cls, name: str, entry: str) -> "Verb":
        target, _, help_ = entry.partition("|")
        module, colon, function = target.partition(":")
        if not (colon and module and function.isidentifier()):
            raise ValueError(f"command {name!r}: entry {entry!r} is not 'package.module:function|help'")
        return cls(name, module, function, help_)

    @property
    def arguments_function(self) -> str:
        return "add_arguments" if self.function == "run" else f"add_{self.function}_arguments"

    def load(self) -> tuple[Callable, Callable]:
        """(add_arguments(parser), run(args)) of this verb; ImportError/AttributeError if missing."""
        mod = importlib.import_module(self.module)
        return getattr(mod, self.arguments_function), getattr(mod, self.function)


def verbs(table: CommandTable, prefix: str = "") -> list[Verb]:
    """Every verb of a table, nested groups flattened (``"mission run"``)."""
    out = []
    for name, entry in table.items():
        full = f"{prefix}{name}"
        out += [Verb.parse(full, entry)] if isinstance(entry, str) else verbs(entry, full + " ")
    return out


def number_type(convert: Callable[[str], float], ok: Callable[[float], bool], requirement: str,
                kind: str = "a number") -> Callable[[str], float]:
    """An argparse type: ``convert(text)`` (else "not KIND"), then ``ok(value)`` (else REQUIREMENT)."""
    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{requirement}: {text!r}")
        return value
    return parse


# The command lines' number types (one definition each for the three programs).
finite_float = number_type(float, math.isfinite, "not a finite number")
positive_float = number_type(float, lambda v: 0 < v < math.inf, "must be a positive number")
fraction = number_type(float, lambda v: 0.0 <= v <= 1.0, "must be in [0, 1]")
positive_int = number_type(int, lambda v: v >= 1, "must be at least 1", "a whole number")
port_number = number_type(int, lambda v: 0 <= v <= 65535, "port must be in 0..65535", "a port number")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


# The parser tree: verb name -> (its parser, its Verb) or (the group's parser, the group's tree).
_Tree = dict[str, "tuple[argparse.ArgumentParser, Verb | _Tree]"]


def _build(parser: argparse.ArgumentParser, table: CommandTable, dest: str) -> _Tree:
    sub = parser.add_subparsers(dest=dest, metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    tree: _Tree = {}
    for name, entry in table.items():
        if isinstance(entry, str):
            verb = Verb.parse(name, entry)
            p = sub.add_parser(name, help=(verb.help or "").replace("%", "%%") or None, description=verb.help or None)
            p.set_defaults(cli_verb=verb)
            tree[name] = (p, verb)
        else:
            p = sub.add_parser(name, help=f"{name} commands")
            tree[name] = (p, _build(p, entry, dest + "_" + name))
    return tree


def _lazy_arguments(p: argparse.ArgumentParser, verb: Verb) -> None:
    try:
        add_arguments, _ = verb.load()
    except (ImportError, AttributeError) as exc:  # a verb whose module is missing must not break the others
        p.set_defaults(cli_import_error=str(exc))
        return
    add_arguments(p)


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
    tree = _build(parser, table, "command")
    # Only import the module of the chosen verb: find it by walking the argv words.
    chosen = _select(tree, argv)
    if chosen is not None:
        _lazy_arguments(*chosen)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if getattr(args, "cli_import_error", None):
        print(f"{prog}: error: this command is unavailable: {args.cli_import_error}", file=sys.stderr)
        return 2
    _, run = args.cli_verb.load()
    try:
        return int(run(args) or 0)
    except RingRotorError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _select(tree: _Tree, argv: list[str]) -> tuple[argparse.ArgumentParser, Verb] | None:
    """Walk the argv words through the nested verb groups; (parser, verb) of the leaf."""
    for word in argv:
        if word.startswith("-"):
            continue
        if word not in tree:
            break
        parser, node = tree[word]
        if isinstance(node, Verb):
            return parser, node
        tree = node
    return None
