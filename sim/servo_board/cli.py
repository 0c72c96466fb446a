"""``ringrotor-sim servo-board``: one simulated servo board on a pty until SIGINT/SIGTERM."""
from __future__ import annotations

import argparse
import signal
import threading

from sim.servo_board.board import open_board
from sim.servo_board.wire import load_serial_faults


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--kind", choices=("auto", "simavr", "shared-lib"), default="auto",
                        help="real firmware under simavr, or the firmware core as a shared library")
    parser.add_argument("--link", metavar="PATH", default=None,
                        help="stable symlink to the pty (default: in a temporary directory)")
    parser.add_argument("--initial-size-m", type=float, default=None, help="start size (default L size)")
    parser.add_argument("--obstruction-m", type=float, default=None,
                        help="width of a grasped object that stops the contraction")
    parser.add_argument("--faults", metavar="FILE", default=None,
                        help="TOML file with a [faults.serial] table (byte errors, scheduled unplugs)")


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    faults = load_serial_faults(args.faults) if args.faults else None
    with open_board(args.kind, initial_size_m=args.initial_size_m, pty_link=args.link, faults=faults) as board:
        board.set_obstruction_min_size_m(args.obstruction_m)
        print(board.pty_path, flush=True)
        print(f"servo board ({board.kind}) on {board.pty_path}; Ctrl-C to stop", flush=True)
        while not stop.wait(0.5):
            pass
    return 0
