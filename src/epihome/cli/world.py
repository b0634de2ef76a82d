"""``epihome capture-target``: render the room's view at a pose (the goal image)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from epihome.cli.app import app, camera_options, check_out_file, fail, parse_triple
from epihome.errors import EpihomeError


@app.command("capture-target")
@click.option("--pose", required=True, help="Robot pose X,Z,PHI_DEG (m, m, deg): --pose=0,0,0")
@click.option(
    "--out", required=True, type=click.Path(path_type=Path), help="Image file (.png, .jpg)."
)
@camera_options("Image size (px).", "Focal length (mm, reference 6 x 6 mm sensor).")
def capture_target(pose: str, out: Path, resolution: str, lens_mm: float) -> None:
    """Render the robot camera's image of the MuJoCo room at POSE and save it."""
    import cv2

    from epihome.world.room import RoomWorld, world_camera

    x, z, phi_deg = parse_triple(pose, "--pose")
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        fail(f"--out {str(out)!r}: use an image file name ending in .png or .jpg")
    check_out_file(out)
    try:
        with RoomWorld(world_camera(resolution, lens_mm)) as world:
            rgb = world.render((x, z, math.radians(phi_deg)))
            cam = world.camera
    except EpihomeError as exc:
        fail(str(exc))
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        fail(f"could not write {out}")
    click.echo(f"target image: {out} ({rgb.shape[1]}x{rgb.shape[0]} px, {cam!r})")
