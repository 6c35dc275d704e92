"""Loading the Rider's MJCF scenes, and the model's fixed dimensions.

The scene files live in the top-level ``models/`` folder, installed as the ``xgo_gym.models``
package so that they are found from any working directory.
"""

from __future__ import annotations

import functools
from pathlib import Path

import mujoco
import numpy as np

from xgo_gym.data import model_folder
from xgo_gym.errors import XgoError
from xgo_gym.sim import SCENES

#: Rough-ground bump height, m (the hfield's z scale in scene_rough.xml).
ROUGH_BUMP_HEIGHT = 0.008


def scene_path(scene: str) -> Path:
    """Path of the MJCF file of a scene: ``"flat"``, ``"slope"`` or ``"rough"``."""
    if scene not in SCENES:
        raise XgoError(f"unknown scene {scene!r}; choose one of {', '.join(SCENES)}")
    return model_folder() / f"scene_{scene}.xml"


def load_model(scene: str = "flat", seed: int | None = 0) -> mujoco.MjModel:
    """Compile a scene; rough ground is drawn from ``seed``."""
    path = scene_path(scene)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # MuJoCo reports missing or malformed files as ValueError
        raise XgoError(f"cannot load the Rider model {path}: {exc}") from exc
    if model.nhfield:
        fill_rough_ground(model, seed)
    return model


@functools.cache
def scene_cameras(scene: str) -> tuple[tuple[str, ...], tuple[int, int]]:
    """The cameras a scene can render from, and its offscreen buffer's (width, height)."""
    model = load_model(scene, seed=0)
    names = tuple(model.camera(i).name for i in range(model.ncam))
    return names, (int(model.vis.global_.offwidth), int(model.vis.global_.offheight))


def fill_rough_ground(model: mujoco.MjModel, seed: int | None) -> None:
    """Fill every height field with smooth random bumps (normalized heights in 0..1)."""
    rng = np.random.default_rng(seed)
    for h in range(model.nhfield):
        nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
        noise = rng.random((nrow // 4 + 2, ncol // 4 + 2))
        # Bilinear upsampling of a coarse grid: bumps ~10 cm across, no cliffs a wheel could catch.
        rows = np.linspace(0, noise.shape[0] - 1.001, nrow)
        cols = np.linspace(0, noise.shape[1] - 1.001, ncol)
        r0, c0 = rows.astype(int), cols.astype(int)
        fr, fc = (rows - r0)[:, None], (cols - c0)[None, :]
        grid = (
            noise[r0][:, c0] * (1 - fr) * (1 - fc)
            + noise[r0 + 1][:, c0] * fr * (1 - fc)
            + noise[r0][:, c0 + 1] * (1 - fr) * fc
            + noise[r0 + 1][:, c0 + 1] * fr * fc
        )
        # Flatten a patch around the origin so that the robot starts on level ground.
        y, x = np.mgrid[-1 : 1 : complex(nrow), -1 : 1 : complex(ncol)]
        grid *= np.clip((np.hypot(x, y) - 0.03) / 0.05, 0.0, 1.0)
        start = model.hfield_adr[h]
        model.hfield_data[start : start + nrow * ncol] = grid.ravel()
