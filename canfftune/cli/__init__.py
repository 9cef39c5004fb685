"""The `canfftune` command line: one module per command; the only place that prints or exits.

Every error is one line on stderr starting with ``error:`` (no traceback, no log lines from
python-can or canopen): a CanfftuneError exits 1 (Ctrl-C during a run: 130), a usage error
(missing or contradictory options) 2, Ctrl-C elsewhere 130 (SIGTERM 143, SIGHUP 129);
``canfftune --debug ...`` shows the traceback and the libraries' log instead.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from typing import IO, Any

import click

from ..errors import CanfftuneError, interrupt_text, signum_of
from ..workflow import interrupts
from .console import err_console


class OneLineUsageError(click.UsageError):
    """A usage error shown as one line (click shows usage, hint and error on three)."""

    def show(self, file: IO[Any] | None = None) -> None:
        """Print the one line (with the command's help hint) on stderr."""
        hint = f" (see '{self.ctx.command_path} --help')" if self.ctx is not None else ""
        err_console.print(
            f"error: {self.format_message()}{hint}",
            style="bold red",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )


def _one_line(err: click.UsageError) -> OneLineUsageError:
    """The usage error as one line."""
    if isinstance(err, OneLineUsageError):
        return err
    return OneLineUsageError(err.format_message(), err.ctx)


def _say(text: str) -> None:
    err_console.print(text, style="bold red", markup=False, highlight=False, soft_wrap=True)


class _Group(click.Group):
    """The command group: one-line errors, libraries' logs off unless --debug, the signal
    handlers of :mod:`canfftune.workflow.interrupts` while a command runs."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if not args and self.no_args_is_help and not ctx.resilient_parsing:
            click.echo(ctx.get_help(), color=ctx.color)  # help asked for by giving nothing
            ctx.exit(0)
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as err:
            raise _one_line(err) from err

    def main(self, args: Sequence[str] | None = None, *a: Any, **kw: Any) -> Any:
        # the libraries log warnings (e.g. python-can's interface imports) through logging's
        # last-resort handler, on stderr; --debug turns them back on
        argv = list(args) if args is not None else None
        if "--debug" not in (argv if argv is not None else sys.argv[1:]):
            root = logging.getLogger()
            if not any(isinstance(h, logging.NullHandler) for h in root.handlers):
                root.addHandler(logging.NullHandler())
        else:
            logging.basicConfig(level=logging.WARNING)
        with interrupts.handling():  # Ctrl-C, SIGTERM, SIGHUP: one line, the rollback finishes
            return super().main(argv, *a, **kw)

    def invoke(self, ctx: click.Context) -> Any:
        debug = bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except click.UsageError as err:
            raise _one_line(err) from err
        except CanfftuneError as err:
            if debug:
                raise
            # exit 2 is a usage error (e.g. no CAN interface given): with the command's help
            hint = f" (see '{ctx.command_path} {ctx.invoked_subcommand} --help')"
            _say(f"error: {err}{hint if err.exit_code == 2 else ''}")
            ctx.exit(err.exit_code)
        except KeyboardInterrupt as err:
            if debug:
                raise
            signum = signum_of(err)
            _say(f"error: {interrupt_text(signum)}")
            ctx.exit(128 + signum)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except Exception as err:  # never a traceback for the user
            if debug:
                raise
            _say(f"internal error: {type(err).__name__}: {err} (rerun with --debug and report it)")
            ctx.exit(1)


@click.group("canfftune", cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.version_option(package_name="canfftune")
def main(debug: bool) -> None:
    """Identify a servo feed axis over CANopen and tune its feedforward gains."""


def _register() -> None:
    from . import identify, restore, scan, sim, tune

    main.add_command(identify.identify)
    main.add_command(tune.tune)
    main.add_command(restore.restore)
    main.add_command(sim.sim)
    main.add_command(scan.scan)


_register()
