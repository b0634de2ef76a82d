"""Command-line interface: ``epihome --help``.

Commands live in one module each and register themselves on the :data:`app` group.
"""

from __future__ import annotations

import click

from epihome.cli import certify as _certify  # noqa: F401  (registers the command)
from epihome.cli import figure as _figure  # noqa: F401
from epihome.cli import pose as _pose  # noqa: F401
from epihome.cli import replay as _replay  # noqa: F401
from epihome.cli import reproduce as _reproduce  # noqa: F401
from epihome.cli import ros as _ros  # noqa: F401
from epihome.cli import simulate as _simulate  # noqa: F401
from epihome.cli import sweep as _sweep  # noqa: F401
from epihome.cli import tune as _tune  # noqa: F401
from epihome.cli import world as _world  # noqa: F401
from epihome.cli.app import app


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``epihome`` script. Every error is one line on stderr (exit 2)."""
    try:
        result = app.main(args=argv, prog_name="epihome", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        hint = ""
        if isinstance(exc, click.UsageError) and exc.ctx is not None:
            hint = f" (see '{exc.ctx.command_path} --help')"
        click.echo(f"epihome: error: {exc.format_message()}{hint}", err=True)
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("epihome: aborted", err=True)
        return 130
    return result if isinstance(result, int) else 0


__all__ = ["app", "main"]
