"""The Click command group and the helpers every command shares.

The commands check their whole input before they work: every option value is converted by a
type that refuses what the command cannot use (:class:`FiniteFloat`, :class:`BoundedInt`,
:class:`Resolution`, :class:`LensMm`), options that the chosen mode would ignore are refused
(:func:`refuse_given`), the work is held to the budgets below (:func:`check_steps`,
:func:`check_memory`) and the output path is checked before anything is written
(:func:`check_out_dir`, :func:`check_out_file`). Every refusal is one line on stderr,
``epihome: error: ...`` (exit code 2), naming the value and what to give instead.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import click
from click.core import ParameterSource

#: Budget of control steps of one run: 10**6 steps are 23 h of simulated time at 12 Hz
#: (``epihome reproduce`` runs 450 s, 5,400 steps; the default 600 s is 7,200).
MAX_STEPS = 10**6
#: Budget of rendered frames of one ``--vision images`` run (rendering, tracking and matching
#: take tens of ms a frame): 10**5 frames are 2.3 h of simulated time at 12 Hz.
MAX_IMAGE_FRAMES = 10**5
#: Budget of the memory a command plans to hold (bytes): 2 GiB.
MAX_MEMORY_BYTES = 2 * 1024**3
#: Points of the synthetic scene (the published simulations use 150; a 10,000-point scene
#: takes about 40 ms a control step, 100,000 points about 0.4 s).
MAX_POINTS = 100_000
#: Worker processes of ``epihome reproduce``.
MAX_WORKERS = 64
#: Field of view (deg) a rendered lens must give on the reference 6 x 6 mm sensor: wider, most
#: of the image is black (beyond MuJoCo's pinhole frustum); narrower, one texel fills it.
FOV_RANGE_DEG = (1.0, 150.0)
#: Where a value counts as given by the user (not a default).
_USER_SOURCES = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT, ParameterSource.PROMPT)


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


def progress_bar() -> Any:
    """The commands' progress bar (rich): bar, done / total, elapsed, ETA, the task's text."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("ETA"),
        TimeRemainingColumn(), TextColumn("{task.description}"), transient=False,
    )  # fmt: skip


def fail(message: str) -> NoReturn:
    """Abort the command with a one-line error (exit 2)."""
    raise OneLineError(message)


def warn(message: str) -> None:
    """One line ``epihome: warning: ...`` on stderr; the command goes on."""
    click.echo(f"epihome: warning: {message}", err=True)


def warn_if_not_certified(gains: Any, observer: str | None = None) -> None:
    """One warning line if a certificate that matters for this run fails (the scaled one only
    when the law runs on rho / rho0, observer ``"none"``): ``simulate``, ``replay`` and
    ``node`` say it alike."""
    from epihome.control.stability import certify

    report = certify(gains)
    certs = [report.local, report.global_] + ([report.scaled] if observer == "none" else [])
    failing = [c for c in certs if not c.holds]
    if not failing:
        return
    first = failing[0]
    condition = first.condition.split(" (margin")[0]
    margin = f"; margin {first.margin:.3g}" if math.isfinite(first.margin) else ""
    rest = [c.name for c in failing[1:]]
    also = (
        f", and so do{'es' if len(rest) == 1 else ''} the {' and '.join(rest)} one" if rest else ""
    )
    also += "s" if len(rest) > 1 else ""
    warn(
        f"gains k_rho={gains.k_rho:g}, k_phi={gains.k_phi:g}, k_alpha={gains.k_alpha:g} are not "
        f"proven stable: the {first.name} certificate fails ({condition}{margin}){also}; running "
        f"anyway (sufficient conditions; see 'epihome certify --k-rho {gains.k_rho:g} --k-phi "
        f"{gains.k_phi:g} --k-alpha {gains.k_alpha:g}')"
    )


# --------------------------------------------------------------------------------------------
# option types
# --------------------------------------------------------------------------------------------


def option_name(param: click.Parameter | None) -> str:
    """``--noise-px`` for an option, the metavar for an argument, ``value`` without one."""
    if param is None:
        return "value"
    if isinstance(param, click.Option) and param.opts:
        return max(param.opts, key=len)
    return param.human_readable_name


def _example(param: click.Parameter | None, example: str | None) -> str:
    if example is not None:
        return f", e.g. {option_name(param)} {example}"
    default = None if param is None else param.default
    if isinstance(default, int | float) and not isinstance(default, bool):
        return f" (default {default:g})"
    return ""


def _as_float(value: Any) -> float:
    """``float(value)``, or NaN for what is not a number (refused by the caller)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class FiniteFloat(click.FloatRange):
    """A finite float, optionally bounded (``min``/``max``, open or closed); NaN and inf are
    refused with a one-line error naming the option, the value and the range."""

    name = "float"

    def __init__(
        self,
        min: float | None = None,  # noqa: A002 (Click's names)
        max: float | None = None,  # noqa: A002
        min_open: bool = False,
        max_open: bool = False,
        example: str | None = None,
    ) -> None:
        super().__init__(min=min, max=max, min_open=min_open, max_open=max_open)
        self.example = example

    def _describe_range(self) -> str:
        # Click writes "[x<=None]" in --help for a range with no bound at all
        if self.min is None and self.max is None:
            return ""
        return super()._describe_range()

    def expected(self) -> str:
        """``a finite number > 0`` and the like."""
        bounds = []
        if self.min is not None:
            bounds.append(f"{'>' if self.min_open else '>='} {self.min:g}")
        if self.max is not None:
            bounds.append(f"{'<' if self.max_open else '<='} {self.max:g}")
        return "a finite number" + (" " + " and ".join(bounds) if bounds else "")

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        number = _as_float(value)
        ok = math.isfinite(number)
        if ok and self.min is not None:
            ok = number > self.min if self.min_open else number >= self.min
        if ok and self.max is not None:
            ok = number < self.max if self.max_open else number <= self.max
        if not ok:
            fail(
                f"{option_name(param)} {value!r}: expected {self.expected()}"
                f"{_example(param, self.example)}"
            )
        return number


class FieldFloat(FiniteFloat):
    """A flag that sets the number field ``name`` of the config class ``cls``: its range (in
    ``--help``) and its check are the field's own :class:`epihome.checks.Check`, so the flag,
    a ``--params`` file and the config object refuse the same values in the same words."""

    def __init__(self, cls: type, name: str, example: str | None = None) -> None:
        from epihome.checks import field_check

        check = field_check(cls, name)
        if check is None or check.kind != "number":
            raise TypeError(f"{cls.__name__}.{name} has no number check")

        def tidy(x: float | None) -> float | None:  # --help prints 0, not 0.0
            return int(x) if x is not None and float(x).is_integer() else x

        super().__init__(tidy(check.lo), tidy(check.hi), check.lo_open, check.hi_open, example)
        self.check = check

    def expected(self) -> str:
        return self.check.describe()

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        from epihome.errors import InvalidParameterError

        try:
            return self.check(value, option_name(param), text=True)
        except InvalidParameterError:
            fail(
                f"{option_name(param)} {value!r}: expected {self.expected()}"
                f"{_example(param, self.example)}"
            )


class BoundedInt(click.IntRange):
    """An integer in ``[min, max]`` (either may be None), with a one-line error naming the
    option, the value and the range (and ``budget``, the constant that sets ``max``)."""

    name = "integer"

    def __init__(
        self,
        min: int | None = None,  # noqa: A002 (Click's names)
        max: int | None = None,  # noqa: A002
        budget: str | None = None,
    ) -> None:
        super().__init__(min=min, max=max)
        self.budget = budget

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> int:
        try:
            number = value if isinstance(value, int) else int(str(value).strip())
        except (TypeError, ValueError):
            number = None
        if number is None or (self.min is not None and number < self.min) or (
            self.max is not None and number > self.max
        ):  # fmt: skip
            if self.max is None:
                span = "" if self.min is None else f" >= {self.min:,}"
            elif self.min is None:
                span = f" <= {self.max:,}"
            else:
                span = f" from {self.min:,} to {self.max:,}"
            notes = [f"{self.budget} budget"] if self.budget and self.max is not None else []
            default = None if param is None else param.default
            if isinstance(default, int) and not isinstance(default, bool):
                notes.append(f"default {default}")
            why = f" ({'; '.join(notes)})" if notes else ""
            fail(f"{option_name(param)} {value!r}: expected a whole number{span}{why}")
        return number


class Resolution(click.ParamType):
    """``WIDTHxHEIGHT`` (px) of a rendered image, e.g. ``640x480``."""

    name = "resolution"

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "WIDTHxHEIGHT"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        from epihome.errors import InvalidParameterError
        from epihome.world.room import parse_resolution

        try:
            w, h = parse_resolution(value)
        except InvalidParameterError as exc:
            fail(f"{option_name(param)} {value!r}: {exc}")
        return f"{w}x{h}"


#: mm: half the reference 6 x 6 mm sensor (``epihome.world.room.SENSOR_MM``; not imported,
#: the world module loads MuJoCo)
_HALF_SENSOR_MM = 3.0


class LensMm(FiniteFloat):
    """Focal length (mm) of the rendered camera on the reference 6 x 6 mm sensor, refused when
    its field of view is outside :data:`FOV_RANGE_DEG` (the image would show nothing)."""

    def __init__(self) -> None:
        lo, hi = (
            _HALF_SENSOR_MM / math.tan(math.radians(fov / 2.0)) for fov in reversed(FOV_RANGE_DEG)
        )
        super().__init__(min=lo, max=hi, example="3")

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        number = _as_float(value)
        if math.isfinite(number) and number > 0:
            fov = math.degrees(2.0 * math.atan(_HALF_SENSOR_MM / number))
            lo_fov, hi_fov = FOV_RANGE_DEG
            if not lo_fov <= fov <= hi_fov:
                fail(
                    f"{option_name(param)} {value!r}: a {number:g} mm lens on the 6 x 6 mm sensor "
                    f"has a {fov:.3g} deg field of view and images nothing useful; give "
                    f"{self.min:.3g} to {self.max:.3g} mm ({lo_fov:g} to {hi_fov:g} deg; 3 mm = "
                    "90 deg, 6 mm = 53 deg)"
                )
        return super().convert(value, param, ctx)


# --------------------------------------------------------------------------------------------
# options several commands share (one definition, so their --help and checks cannot drift)
# --------------------------------------------------------------------------------------------

_F = TypeVar("_F", bound=Callable[..., Any])
#: The law's gains as options: the field of ``Gains`` and the state variable it multiplies.
_GAIN_OPTIONS = (("k_rho", "rho"), ("k_phi", "phi"), ("k_alpha", "alpha"))


def gain_options(defaults: bool = True) -> Callable[[_F], _F]:
    """``--k-rho``, ``--k-phi``, ``--k-alpha``, checked as the fields of
    :class:`~epihome.control.law.Gains`. With ``defaults`` they default to the reference gains
    (shown in ``--help``); without, to None (``replay`` and ``node`` then take a ``--params``
    file's)."""
    from epihome.control.law import Gains

    reference = Gains.reference()

    def decorate(f: _F) -> _F:
        # applied last to first, as stacked decorators are, so --help lists them in order
        for name, state in reversed(_GAIN_OPTIONS):
            shown = {"default": getattr(reference, name), "show_default": True}
            f = click.option(
                f"--{name.replace('_', '-')}",
                type=FieldFloat(Gains, name),
                help=f"Gain on {state} (1/s).",
                **(shown if defaults else {}),
            )(f)
        return f

    return decorate


def field_option(flag: str, cls: type, name: str, help: str) -> Callable[[_F], _F]:
    """``flag``: the number field ``name`` of the config class ``cls`` (:class:`FieldFloat`),
    defaulting to the field's own default (shown in ``--help``), so the two cannot drift."""
    default = next(f.default for f in dataclasses.fields(cls) if f.name == name)
    return click.option(
        flag, type=FieldFloat(cls, name), default=default, show_default=True, help=help
    )


def camera_options(resolution_help: str | None, lens_help: str) -> Callable[[_F], _F]:
    """``--resolution`` and ``--lens-mm`` of the rendered camera (640x480 px, 3 mm on the 6 x 6
    mm sensor: the reference camera, shown in ``--help``), with each command's help text."""

    def decorate(f: _F) -> _F:
        # applied last to first, as stacked decorators are, so --help lists them in order
        f = click.option(
            "--lens-mm", type=LensMm(), default=3.0, show_default=True, help=lens_help
        )(f)
        return click.option(
            "--resolution",
            type=Resolution(),
            default="640x480",
            show_default=True,
            help=resolution_help,
        )(f)

    return decorate


def mount_options(what: str = "") -> Callable[[_F], _F]:
    """``--camera-pitch-deg`` and ``--camera-roll-deg``: the camera's mount on the robot
    (:class:`~epihome.perception.camera.Mount`, checked as its fields; 0 = level, shown in
    ``--help``); ``what`` is prepended to the help (e.g. ``"--vision images: "``)."""
    from epihome.perception.camera import Mount

    helps = (
        ("pitch_deg", "Camera pitch on the robot (deg; > 0 = down, towards the floor)."),
        ("roll_deg", "Camera roll about its optical axis (deg; > 0 = image right side down)."),
    )

    def decorate(f: _F) -> _F:
        for name, text in reversed(helps):
            f = click.option(
                f"--camera-{name.replace('_', '-')}",
                f"camera_{name}",
                type=FieldFloat(Mount, name, example="6"),
                default=0.0,
                show_default=True,
                help=what + text,
            )(f)
        return f

    return decorate


def mount_of(pitch_deg: float, roll_deg: float) -> Any:
    """The :class:`~epihome.perception.camera.Mount` of the two options, None when level (so
    that a level camera stays the camera without a mount)."""
    from epihome.perception.camera import Mount

    return None if pitch_deg == 0.0 and roll_deg == 0.0 else Mount(pitch_deg, roll_deg)


def seed_option(name: str, default: int | None, help: str) -> Callable[[_F], _F]:
    """A random seed ``name`` (an integer >= 0); a ``default`` other than None is shown in
    ``--help``."""
    return click.option(
        name, type=BoundedInt(min=0), default=default, show_default=default is not None, help=help
    )


def out_dir_option() -> Callable[[_F], _F]:
    """``--out``: the folder a command writes its run to (:func:`default_out_dir` if not
    given)."""
    return click.option(
        "--out", type=click.Path(path_type=Path), help="Output folder [runs/<timestamp>]."
    )


# --------------------------------------------------------------------------------------------
# checks of the whole command line
# --------------------------------------------------------------------------------------------


def given(ctx: click.Context, name: str) -> bool:
    """Whether the user gave parameter ``name`` (command line or environment), not a default."""
    return ctx.get_parameter_source(name) in _USER_SOURCES


def param_option(ctx: click.Context, name: str) -> str:
    """The option string (``--noise-px``) of parameter ``name`` of the current command."""
    for param in ctx.command.params:
        if param.name == name:
            return option_name(param)
    return name


def refuse_given(ctx: click.Context, names: Iterable[str], reason: str) -> None:
    """Fail if the user gave any of the parameters ``names``: ``"{--option} {reason}"``."""
    for name in names:
        if given(ctx, name):
            fail(f"{param_option(ctx, name)} {reason}")


def check_steps(
    duration_s: float, dt_s: float, budget: int = MAX_STEPS, what: str = "control steps",
    name: str = "MAX_STEPS",
) -> int:  # fmt: skip
    """The number of periods of ``duration_s`` at ``dt_s``; fail above ``budget``."""
    steps = duration_s / dt_s
    if not steps <= budget:
        fail(
            f"--duration {duration_s:g} s at --dt {dt_s:g} s is {steps:.3g} {what}, more than "
            f"the budget of {budget:,} per run ({name}); lower --duration (to {budget * dt_s:.6g} "
            f"s or less at this --dt) or raise --dt"
        )
    return int(round(steps))


def check_memory(n_bytes: float, what: str, lower: str) -> None:
    """Fail if ``what`` would need more than :data:`MAX_MEMORY_BYTES`; ``lower`` names the
    option(s) to lower."""
    if not n_bytes <= MAX_MEMORY_BYTES:
        fail(
            f"{what} needs about {n_bytes / 1024**3:.3g} GiB, more than the budget of "
            f"{MAX_MEMORY_BYTES / 1024**3:g} GiB (MAX_MEMORY_BYTES); lower {lower}"
        )


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (a symlink counts as existing)."""
    p = path.absolute()
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _check_writable_dir(folder: Path, option: str, path: Path) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".epihome-write-check-", dir=folder)
    except OSError as exc:
        fail(
            f"{option} {str(path)!r}: cannot write in {str(folder)!r} "
            f"({exc.strerror or exc}); choose a folder you can write to"
        )
    os.close(fd)
    os.unlink(probe)


def check_out_dir(path: Path, option: str = "--out") -> Path:
    """Fail unless ``path`` is, or can be made, a folder this process can write in. Creates
    nothing (writability is tested with a temporary file in ``path`` or its nearest existing
    ancestor, removed at once)."""
    try:
        base = _nearest_existing(path)
        if not base.is_dir():
            if base == path.absolute():
                fail(f"{option} {str(path)!r} is an existing file; give a folder (new or existing)")
            fail(
                f"{option} {str(path)!r}: {str(base)!r} is a file, so no folder can be made in "
                f"it; choose another {option}"
            )
    except OSError as exc:
        fail(f"{option} {str(path)!r}: {exc.strerror or exc}; choose another {option}")
    _check_writable_dir(base, option, path)
    return path


def check_out_file(path: Path, option: str = "--out", example: str = "target.png") -> Path:
    """Fail unless the file ``path`` can be written (its folder may not exist yet). Creates
    nothing. ``example``: a file name for the message."""
    if path.is_dir():
        fail(f"{option} {str(path)!r} is a folder; give a file name, e.g. {option} {example}")
    if path.exists():
        if not os.access(path, os.W_OK):
            fail(f"{option} {str(path)!r}: the file is not writable; choose another {option}")
        return path
    parent = path.parent if str(path.parent) else Path(".")
    base = _nearest_existing(parent)
    if not base.is_dir():
        fail(
            f"{option} {str(path)!r}: {str(base)!r} is a file, not a folder; choose another "
            f"{option}"
        )
    _check_writable_dir(base, option, path)
    return path


def check_record_file(path: Path | None) -> Path | None:
    """``--record``: None when not given, else an MCAP file that can be written
    (:func:`check_out_file`)."""
    return None if path is None else check_out_file(path, "--record", "run.mcap")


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


def read_rgb(path: Path, option: str = "--target") -> Any:
    """An image file as ``(H, W, 3)`` RGB uint8, or a one-line error naming ``option``."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        fail(f"{option} {str(path)!r}: not an image file OpenCV can read (png, jpg, ...)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
