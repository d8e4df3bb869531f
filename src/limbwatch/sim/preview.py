"""Render a simulated trial with PyBullet's CPU renderer (TinyRenderer) to a GIF or PNG frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from limbwatch.errors import SimulationError
from limbwatch.sim.engine import TrialSpec, run_trial


def render_preview(spec: TrialSpec, path: str | Path, *, seconds: float = 6.0, fps: float = 15.0,
                   width: int = 320, height: int = 240) -> Path:
    """Frames of ``spec`` from 1 s before the gait starts, following the robot.

    ``path`` ending in ``.gif`` writes an animated GIF; anything else is a folder
    of numbered PNG frames. Returns ``path``.
    """
    import pybullet as p
    from PIL import Image

    path = Path(path)
    every = max(1, int(round(1000.0 / fps)))
    first = -1000
    last = first + int(seconds * 1000)
    frames: list[Image.Image] = []

    def on_step(k, robot, ctl, body, q, dq, current):
        if k < first or k > last or (k - first) % every:
            return
        target = body.position_m.tolist()
        view = p.computeViewMatrixFromYawPitchRoll(target, 0.9, 50.0, -20.0, 0.0, 2,
                                                   physicsClientId=robot.cid)
        proj = p.computeProjectionMatrixFOV(60.0, width / height, 0.05, 10.0, physicsClientId=robot.cid)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                           physicsClientId=robot.cid)
        img = np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[:, :, :3]
        frames.append(Image.fromarray(img))

    import dataclasses

    short = dataclasses.replace(spec, gait_s=min(spec.gait_s, max(seconds - 1.0, 1.0)),
                                stand_before_s=min(spec.stand_before_s, 1.5), stand_after_s=1.0)
    run_trial(short, on_step=on_step)
    if not frames:
        raise SimulationError("the preview rendered no frames")
    if path.suffix.lower() == ".gif":
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp.gif")
        frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=int(math.ceil(1000 / fps)), loop=0)
        tmp.replace(path)
    else:
        path.mkdir(parents=True, exist_ok=True)
        for i, f in enumerate(frames):
            f.save(path / f"frame_{i:04d}.png")
    return path
