"""The `canfftune` command line: one module per command; the only place that prints or exits.

Every CanfftuneError becomes one red line on stderr and exit code 1 (usage errors: 2, Ctrl-C:
130); ``canfftune --debug ...`` shows the traceback instead.
"""

from __future__ import annotations

from typing import Any

import click

from ..errors import CanfftuneError
from .console import err_console


class _Group(click.Group):
    def invoke(self, ctx: click.Context) -> Any:
        debug = bool(ctx.params.get("debug"))
        try:
            return super().invoke(ctx)
        except CanfftuneError as err:
            if debug:
                raise
            err_console.print(f"error: {err}", style="bold red", markup=False, highlight=False,
                              soft_wrap=True)
            ctx.exit(err.exit_code)
        except KeyboardInterrupt:
            if debug:
                raise
            err_console.print("interrupted", style="bold red")
            ctx.exit(130)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except Exception as err:  # never a traceback for the user
            if debug:
                raise
            err_console.print(f"internal error: {type(err).__name__}: {err} (rerun with --debug "
                              "and report it)", style="bold red", markup=False, highlight=False,
                              soft_wrap=True)
            ctx.exit(1)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.version_option(package_name="canfftune")
def main(debug: bool) -> None:
    """Identify a servo feed axis over CANopen and tune its feedforward gains."""


def _register() -> None:
    from . import identify, restore, sim, tune

    main.add_command(identify.identify)
    main.add_command(tune.tune)
    main.add_command(restore.restore)
    main.add_command(sim.sim)


_register()
