"""The Click command group and the helpers every command shares."""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path
from typing import NoReturn

import click


class OneLineError(click.ClickException):
    """A usage or input error shown as one line: ``epihome: error: ...`` (exit 2)."""

    exit_code = 2

    def show(self, file=None) -> None:  # noqa: ANN001 (Click's signature)
        click.echo(f"epihome: error: {self.format_message()}", err=True)


@click.group(
    name="epihome",
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(package_name="epihome")
def app() -> None:
    """Visual homing of a unicycle robot through the essential matrix and a virtual target."""


@app.group()
def figure() -> None:
    """Figures of the published experiments."""


def fail(message: str) -> NoReturn:
    """Abort the command with a one-line error (exit 2)."""
    raise OneLineError(message)


def parse_triple(text: str, option: str, names: str = "X,Z,PHI_DEG") -> tuple[float, ...]:
    """``"-4,-6,-50"`` -> ``(-4.0, -6.0, -50.0)``; anything else is a one-line error."""
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        fail(f"{option} {text!r}: expected three finite numbers {names}, e.g. {option}=-4,-6,-50")
    return values


def default_out_dir(root: str = "runs") -> Path:
    """``runs/<timestamp>/`` (local time, to the second)."""
    return Path(root) / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
