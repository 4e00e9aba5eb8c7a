"""`octo-sitl`: fly the paper's octorotor in process, as a PX4 simulator, or on a loopback
stack. Bad options or files give one error line and exit code 2."""

from __future__ import annotations

import gc
import signal
import sys
import threading

from octo_sitl import __version__
from octo_sitl.cli import (
    airframe,
    autopilot,
    campaign,
    companion,
    fly,
    plant,
    px4,
    stack,
    tune,
)
from octo_sitl.cli.common import EXIT_USAGE, Parser
from octo_sitl.errors import ConfigError

COMMANDS = (fly, plant, airframe, px4, autopilot, companion, stack, campaign, tune)  # --help order


def build_parser() -> Parser:
    """The `octo-sitl` parser with every command's subparser."""
    parser = Parser(prog="octo-sitl", description=" ".join(__doc__.split()))
    parser.add_argument("--version", action="version", version=f"octo-sitl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `octo-sitl` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"octo-sitl {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"octo-sitl {args.command}: interrupted", file=sys.stderr)
        return 130


def run() -> None:
    """The `octo-sitl` console script and `python -m octo_sitl.cli`: `main`, then exit with
    its code. The objects left are frozen first: the interpreter's last garbage collection,
    over numba's and numpy's objects, took about 0.2 s of every command's exit (measured), and
    nothing of ours waits for it (files are closed by then).

    A SIGINT ignored from the start (a non-interactive shell's `cmd &` ignores it for the
    job) is a stop request again, as documented for every long-running command: ignored, the
    command ran on and whoever stopped it killed it a grace period later, orphaning PX4."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    code = main()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # done: a late Ctrl-C must not kill the
        #                                               exit (exit -2 instead of the code)
    sys.stdout.flush()
    sys.stderr.flush()
    gc.freeze()
    sys.exit(code)
