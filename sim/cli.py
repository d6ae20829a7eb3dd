"""The ``qpmpc`` command line (see ../shared/CONTRACT.md).

Each sub-command lives in a module of its own, named in :data:`COMMANDS`, which defines
``add_arguments(parser)`` and ``main(args) -> int``. Only the module of the command being run is
imported (so ``qpmpc check`` starts quickly and a new command is one module and one line here).

Invalid input exits 2 with ``error: <file>: <field>: <problem>`` lines (argparse's own errors
included: ``error: (command line): <argument>: <problem>``); an interrupt exits 130; an
unexpected internal error exits 1 with one line, never a traceback (set ``QPMPC_DEBUG=1`` to see
it).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import os
import sys

#: command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "check": ("sim.files", "validate a mission, station or vehicle file"),
    "run": ("sim.flight", "fly a mission closed-loop in the MuJoCo plant"),
    "bench": ("sim.bench", "measure controller step times"),
    "table": ("sim.table", "fly the paper's cases and write the comparison table"),
    "campaign": ("sim.campaign", "seeded Monte Carlo of fault-injected flights"),
    "report": ("sim.report", "build the safety-case report (HTML, Markdown, claims.json) from run, table, campaign and bench outputs"),
    "export-c": ("sim.export_c", "export the controller's QP as C (OSQP code generation) with a demo"),
    "plan": ("sim.autonomy.plan", "generate inspection points that cover a station body and write a mission"),
}


class UsageError(Exception):
    """A command line argparse refused (exit 2, in the contract's error format)."""


class _Parser(argparse.ArgumentParser):
    """argparse with the contract's error line instead of its usage dump."""

    def error(self, message: str):  # noqa: D401 - argparse's hook
        raise UsageError(message)


def _format_usage_error(message: str) -> str:
    # argparse says e.g. "argument --mode: invalid choice: 'x' (choose from 'flyby', 'linger')"
    field = "(arguments)"
    if message.startswith("argument "):
        head, _, rest = message[len("argument "):].partition(": ")
        field, message = head, rest or message
    elif message.startswith("unrecognized arguments: "):
        field, message = message[len("unrecognized arguments: "):], "unknown argument"
    return f"error: (command line): {field}: {message}"


def _command_word(argv: list[str]) -> str | None:
    for a in argv:
        if not a.startswith("-"):
            return a
    return None


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser, with the arguments of the command named in ``argv`` (only that one imported)."""
    p = _Parser(prog="qpmpc", description="Safe free-flyer inspection: MPC, safety monitor, MuJoCo simulator.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    word = _command_word(argv)
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        if name == word:
            mod = importlib.import_module(module)
            mod.add_arguments(sp)
            sp.set_defaults(_module=mod)
    return p


#: what the command line needs beyond the core library (the ``[sim]`` extra), by import name
SIM_MODULES = ("mujoco", "yaml", "pydantic", "fcl")
MISSING_SIM = "error: qpmpc: the command line needs the simulator: pip install 'freeflyer-qpmpc[sim]'"


def main(argv: list[str] | None = None) -> int:
    try:  # everything, imports included, inside the handlers: an early Ctrl-C is still exit 130
        return _main(argv)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `qpmpc check FILE | head -1`: the reader left; not an internal error
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 141  # 128 + SIGPIPE, as a shell reports it


def _main(argv: list[str] | None) -> int:
    logging.basicConfig(level=os.environ.get("QPMPC_LOG", "WARNING"), format="%(levelname)s %(name)s: %(message)s")
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(importlib.util.find_spec(m) is None for m in SIM_MODULES):  # the core install: the library alone
        print(MISSING_SIM, file=sys.stderr)
        return 2
    from .files import InputError

    try:
        try:
            args = build_parser(argv).parse_args(argv)
        except UsageError as exc:
            print(_format_usage_error(str(exc)), file=sys.stderr)
            return 2
        code = int(args._module.main(args))
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers
        return code
    except InputError as exc:  # invalid input of any command: one line per problem, exit 2
        print(exc.format(), file=sys.stderr)
        return 2
    except (KeyboardInterrupt, BrokenPipeError):
        raise
    except Exception as exc:  # the last line of defence: one line, exit 1
        if os.environ.get("QPMPC_DEBUG"):
            raise
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
