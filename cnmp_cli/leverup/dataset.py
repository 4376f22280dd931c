"""The lever-up file: ``/shapes/shape_<i>/{corners, force_points, force_edges, labels}`` (HDF5, a sibling
of the demonstration format), recorded in PyBullet and read back validated."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.leverup.shapes import POINTS_PER_EDGE, RADIUS, Shape, centroid, draw_shape
from cnmp_cli.outputs import LEVER_UP as LEVER_UP_FILE
from cnmp_cli.outputs import claim
from cnmp_cli.sim.leverup import RAMP_S, THICKNESS, TILT

FORMAT = "cnmp-lever-up"


def record_lever_up(
    path: str | Path,
    n_shapes: int = 100,
    seed: int = 0,
    on_shape: Callable[[int, int], None] | None = None,
    force: bool = False,
) -> tuple[Path, float]:
    """Simulate ``n_shapes`` random shapes x 5 force points per edge and write them; (path, seconds).
    Written to a temporary file and renamed when complete, so an interrupted run leaves no broken file;
    an existing ``path`` of another kind is replaced then, only with ``force``."""
    path = Path(path)
    claim(path, LEVER_UP_FILE, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    from cnmp_cli.sim.leverup import LeverUpWorld

    world = LeverUpWorld()
    t0 = time.perf_counter()
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = 1
            f.attrs["settings"] = json.dumps(
                {
                    "seed": seed,
                    "radius_m": RADIUS,
                    "thickness_m": THICKNESS,
                    "tilt_rad": TILT,
                    "ramp_s": RAMP_S,
                    "points_per_edge": POINTS_PER_EDGE,
                }
            )
            group = f.create_group("shapes")
            for i in range(n_shapes):
                corners, points, edges = draw_shape(seed, i)
                world.set_shape(corners, centroid(corners))
                labels = np.stack([world.lever_up(pt) for pt in points])
                g = group.create_group(f"shape_{i}")
                g["corners"], g["force_points"], g["force_edges"] = corners, points, edges
                g["labels"] = labels.astype(np.uint8)
                if on_shape:
                    on_shape(i + 1, n_shapes)
        claim(path, LEVER_UP_FILE, force, remove=True)
        os.replace(tmp, path)
    finally:
        world.close()
        tmp.unlink(missing_ok=True)
    return path, time.perf_counter() - t0


def recorded_lift(path: str | Path) -> dict:
    """The lift a lever-up file was recorded with: {"ramp_s": s or None (files before the setting: 2 s),
    "tilt_rad": rad}."""
    with h5py.File(path, "r") as f:
        settings = json.loads(f.attrs.get("settings", "{}"))
    return {"ramp_s": settings.get("ramp_s"), "tilt_rad": settings.get("tilt_rad")}


def records_this_lift(path: str | Path) -> bool:
    """Whether ``path`` was recorded with the lift in use (``RAMP_S``, ``TILT``)."""
    return recorded_lift(path) == {"ramp_s": RAMP_S, "tilt_rad": TILT}


def load_lever_up(path: str | Path) -> list[Shape]:
    """Read and validate a lever-up file; a CnmpError naming the file and what is wrong otherwise."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CnmpError(f"{path}: not a lever-up file (format attribute {FORMAT!r} missing)")
            shapes = []
            for name in sorted(f["shapes"], key=lambda n: int(n.split("_")[1])):
                g = f["shapes"][name]
                s = Shape(g["corners"][()], g["force_points"][()], g["force_edges"][()], g["labels"][()] > 0)
                k, n = len(s.corners), len(s.force_points)
                if s.corners.shape != (k, 2) or s.labels.shape != (n, k) or not np.isfinite(s.corners).all():
                    raise CnmpError(
                        f"{path}: shapes/{name} has inconsistent shapes or NaN, expected corners "
                        "(K, 2), force_points (F, 2), labels (F, K)"
                    )
                shapes.append(s)
    except OSError as exc:
        raise CnmpError(f"{path}: cannot read as HDF5 ({exc})") from exc
    except KeyError as exc:
        raise CnmpError(f"{path}: missing {exc}, expected /shapes/shape_<i>/...") from exc
    if not shapes:
        raise CnmpError(f"{path}: holds no shapes")
    return shapes
