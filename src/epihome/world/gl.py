"""Choose MuJoCo's offscreen OpenGL backend before ``mujoco`` is imported.

MuJoCo reads ``MUJOCO_GL`` once, when the module is imported, so the backend cannot be switched
afterwards in the same process. :func:`ensure_gl_backend` therefore probes each candidate in a
short child process (``import mujoco; GLContext(16, 16).make_current()``), in the order
``egl`` (GPU or Mesa's software EGL), then ``osmesa`` (pure software), sets ``MUJOCO_GL`` to
the first that works and caches the choice for the process. A ``MUJOCO_GL`` set by the user is
respected and only checked. When nothing works, :class:`RenderingUnavailableError` says what
each backend answered and how to fix it, in one message.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable

from epihome.errors import RenderingUnavailableError

#: Backends tried, in order, when ``MUJOCO_GL`` is not set.
CANDIDATES: tuple[str, ...] = ("egl", "osmesa")
# A renderer of an empty model; warnings count as failures (GLFW reports failures as warnings).
_PROBE = "\n".join((
    "import warnings",
    "warnings.simplefilter('error')",
    "import mujoco",
    "r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 16, 16)",
    "r.render()",
    "r.close()",
))  # fmt: skip
_FIX = (
    "install an offscreen OpenGL library (Debian/Ubuntu: `apt-get install libegl1 "
    "libgl1-mesa-dri` for EGL, or `libosmesa6` for OSMesa), or set MUJOCO_GL to a backend "
    "that works here"
)
_chosen: str | None = None


def probe_backend(name: str, timeout_s: float = 60.0) -> str | None:
    """``None`` if MuJoCo can create an offscreen context with ``MUJOCO_GL=name``, else the
    last line of its error."""
    env = dict(os.environ, MUJOCO_GL=name)
    # PyOpenGL must load the same platform; an inherited value (say ``egl`` from an earlier
    # choice in this process) would make an ``osmesa`` probe fail for the wrong reason.
    env.pop("PYOPENGL_PLATFORM", None)
    if name in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = name
    try:
        res = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
            timeout=timeout_s,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{type(exc).__name__}: {exc}"
    if res.returncode == 0:
        return None
    lines = [ln.strip() for ln in (res.stderr or res.stdout).splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {res.returncode}"


def ensure_gl_backend(candidates: tuple[str, ...] = CANDIDATES) -> str:
    """Set ``MUJOCO_GL`` to a working offscreen backend and return its name.

    Raises :class:`RenderingUnavailableError` (one message: every backend's answer and the
    fix) if none works. Cheap after the first call.
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if "mujoco" in sys.modules:
        # Too late to choose: MuJoCo already read MUJOCO_GL; the renderer will report.
        _chosen = user or "default"
        return _chosen
    name = select_backend((user,) if user else tuple(candidates), user_set=bool(user))
    os.environ["MUJOCO_GL"] = name
    if name in ("egl", "osmesa"):
        os.environ["PYOPENGL_PLATFORM"] = name
    _chosen = name
    return name


def select_backend(
    candidates: tuple[str, ...],
    probe: Callable[[str], str | None] = probe_backend,
    user_set: bool = False,
) -> str:
    """The first of ``candidates`` that ``probe`` accepts; else
    :class:`RenderingUnavailableError` with every answer and the fix, in one line."""
    answers = []
    for name in candidates:
        err = probe(name)
        if err is None:
            return name
        answers.append(f"MUJOCO_GL={name}: {err}")
    how = "the MUJOCO_GL you set does not work" if user_set else "no offscreen backend works"
    raise RenderingUnavailableError(
        f"cannot render the world offscreen, {how} ({'; '.join(answers)}); {_FIX}"
    )


def reset_choice() -> None:
    """Forget the cached backend (tests)."""
    global _chosen
    _chosen = None


__all__ = [
    "CANDIDATES",
    "RenderingUnavailableError",
    "ensure_gl_backend",
    "probe_backend",
    "reset_choice",
    "select_backend",
]
