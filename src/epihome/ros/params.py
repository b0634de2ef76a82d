"""The node's ROS 2 parameters file: ``epihome: {ros__parameters: {...}}``.

As ``ros2 run ... --ros-args --params-file FILE.yaml`` reads it: the node's name (``epihome``)
or ``/**`` at the top, then ``ros__parameters``; nested mappings are dotted names. Keys::

    epihome:
      ros__parameters:
        k_rho: 0.12            # gains of the law (1/s)
        k_phi: 0.4
        k_alpha: 0.8
        limits: p3dx           # or none, or [v_max m/s, omega_max deg/s, a_max m/s^2,
                               #            alpha_max deg/s^2]
        deadband: [0.05, 5.7]  # the base's minimum speeds [m/s, deg/s] (default: none)
        stamped: false         # node settings (NodeConfig)
        compressed: false
        capture_target: false
        debug_image: false
        search: false          # turn to find the target, retry (pipeline.recovery)
        watchdog_s: 0.5
        camera_pitch_deg: 6.0  # camera mount (deg): base_link -> optical frame rotation
        camera_roll_deg: 0.0   # beyond the axis swap; pitch > 0 down, roll > 0 right down
        homing:                # HomingConfig fields (numbers, strings, booleans)
          threshold_px: 1.0
          solver: upright
        image:                 # ImageConfig fields
          max_tracks: 300

An unknown key is an error naming it and the keys allowed (a typo must not pass silently).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from epihome.checks import choice, field_check
from epihome.control.law import Gains
from epihome.control.limits import RobotLimits, parse_deadband
from epihome.errors import InvalidParameterError
from epihome.observer.scale import OBSERVERS
from epihome.pipeline.homing import HomingConfig
from epihome.pipeline.image_homing import ImageConfig

NODE_KEYS = (
    "stamped", "compressed", "capture_target", "debug_image", "watchdog_s", "camera_pitch_deg",
    "camera_roll_deg", "search",
)  # fmt: skip
GAIN_KEYS = ("k_rho", "k_phi", "k_alpha")
_SCALAR = (bool, int, float, str)


def _fields(cls: type, skip: tuple[str, ...]) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if default is None or isinstance(default, _SCALAR):
            out[f.name] = f
    return out


HOMING_KEYS = _fields(HomingConfig, ("gains", "saturation", "limits", "observer"))
HOMING_KEYS["observer"] = None  # a name ("lsq", "paper", "none")
IMAGE_KEYS = _fields(ImageConfig, ("tracker", "grid"))


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def read_params(path: str | Path, node_name: str = "epihome") -> dict[str, Any]:
    """The node's parameters as a flat dict of dotted names (checked against the keys)."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise InvalidParameterError(f"parameters file {str(path)!r} does not exist")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise InvalidParameterError(f"parameters file {p.name}: not YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise InvalidParameterError(
            f"parameters file {p.name}: expected '{node_name}: {{ros__parameters: {{...}}}}'"
        )
    section = doc.get(node_name, doc.get(f"/{node_name}", doc.get("/**")))
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise InvalidParameterError(
            f"parameters file {p.name}: no '{node_name}' (or '/**') section with "
            f"'ros__parameters' (top-level keys: {', '.join(map(str, doc)) or 'none'})"
        )
    flat = _flatten(section["ros__parameters"])
    allowed = (
        set(GAIN_KEYS) | set(NODE_KEYS) | {"limits", "deadband"}
        | {f"homing.{k}" for k in HOMING_KEYS} | {f"image.{k}" for k in IMAGE_KEYS}
    )  # fmt: skip
    unknown = sorted(set(flat) - allowed)
    if unknown:
        raise InvalidParameterError(
            f"parameters file {p.name}: unknown parameter(s) {', '.join(unknown)}; allowed: "
            f"{', '.join(sorted(allowed))}"
        )
    return flat


def parse_limits(value: Any) -> RobotLimits | None:
    """``"p3dx"``, ``"none"`` or ``[v_max, omega_max_deg, a_max, alpha_max_deg]``."""
    if isinstance(value, list | tuple):
        value = ",".join(str(v) for v in value)
    return RobotLimits.parse(str(value))


def with_deadband(homing: HomingConfig, value: Any, key: str) -> HomingConfig:
    """``homing`` on a base with the deadband ``value`` (``[v_min m/s, omega_min deg/s]`` or
    ``"V,W"``); ``key`` names it in the message. Needs limits (the deadband is one)."""
    try:
        v_min, omega_min = parse_deadband(value)[:2]
        if homing.limits is None:
            raise InvalidParameterError("limits are none: the deadband is one of the limits; "
                                        "use limits p3dx or V,W,A,ALPHA")  # fmt: skip
        return dataclasses.replace(homing, limits=homing.limits.with_deadband(v_min, omega_min))
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"{key}: {exc}") from None


def configs_from_params(
    flat: dict[str, Any], gains: dict[str, float] | None = None
) -> tuple[HomingConfig, ImageConfig, dict[str, Any]]:
    """``(HomingConfig, ImageConfig, node settings)`` from :func:`read_params`'s dict;
    ``gains`` (from the command line) override the file's. Each value passes its field's own
    check (:func:`epihome.checks.field_check`: the same one the config object and the CLI flag
    run), as text, so a YAML ``1e9`` is the number; ``k_rho: fast`` or ``true`` and
    ``stamped: "yes"`` are refused by name."""
    g = {k: _typed(Gains, k, flat[k], k) for k in GAIN_KEYS if k in flat}
    g.update({k: v for k, v in (gains or {}).items() if v is not None})
    homing_kw = {
        k.split(".", 1)[1]: _typed(HomingConfig, k.split(".", 1)[1], v, k)
        for k, v in flat.items() if k.startswith("homing.")
    }  # fmt: skip
    image_kw = {
        k.split(".", 1)[1]: _typed(ImageConfig, k.split(".", 1)[1], v, k)
        for k, v in flat.items() if k.startswith("image.")
    }  # fmt: skip
    if "limits" in flat:
        homing_kw["limits"] = parse_limits(flat["limits"])
    homing_kw["gains"] = Gains(**g)
    try:
        homing = HomingConfig(**homing_kw)
        image = ImageConfig(**image_kw)
    except TypeError as exc:  # a value of the wrong kind for a field
        raise InvalidParameterError(f"parameters: {exc}") from None
    if "deadband" in flat:
        homing = with_deadband(homing, flat["deadband"], "deadband")
    node: dict[str, Any] = {}
    if any(k in flat for k in NODE_KEYS):
        from epihome.ros.node import NodeConfig  # the DDS stack: only for a node's settings

        node = {k: _typed(NodeConfig, k, flat[k], k) for k in NODE_KEYS if k in flat}
    return homing, image, node


def _typed(cls: type, name: str, value: Any, key: str) -> Any:
    """``value`` through the check of field ``name`` of ``cls`` (``key``: its dotted name in
    the file, for the message); a field without one (``y_ratio``, ``alpha_star``) takes a
    number spelled as text as that number, and its config object checks the rest."""
    if cls is HomingConfig and name == "observer":
        return choice(OBSERVERS)(value, key)
    check = field_check(cls, name)
    if check is not None:
        return check(value, key, text=True)
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return value
    return value


__all__ = ["configs_from_params", "parse_limits", "read_params", "with_deadband"]
