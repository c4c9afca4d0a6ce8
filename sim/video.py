"""Offscreen pictures of the world: a short animated GIF of a walk, a PNG snapshot.

Frames are taken as copies of the world's state while it runs (cheap) and rendered at the end
(MuJoCo's offscreen renderer: 0.3-0.7 s a 640x480 frame on a CPU), so rendering never holds up
the world's clock. The camera follows the body. Pillow (already a dependency, through
matplotlib) writes the files: no video codec needed.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

FORMATS = (".gif", ".png")


def check_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"video {p}: the format is chosen by the suffix, one of {', '.join(FORMATS)} (animated GIF, or one PNG picture)")
    return p


class FrameRecorder:
    """``capture(world)`` after each tick keeps a frame every ``1 / fps`` simulated seconds, up
    to ``max_frames`` (the GIF then shows the walk's start); the latest state is kept always
    (the PNG is the end of the walk)."""

    def __init__(self, fps: float = 10.0, max_frames: int = 600):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.fps = fps
        self.max_frames = max_frames
        self.frames: list[tuple[float, np.ndarray]] = []  # (time, qpos)
        self.last: tuple[float, np.ndarray] | None = None  # the latest (time, qpos) captured
        self._next_t = 0.0
        self.model = None

    def capture(self, world) -> None:
        self.model = world.model
        self.last = (world.time_s, world.data.qpos.copy())
        if world.time_s + 1e-9 >= self._next_t and len(self.frames) < self.max_frames:
            self.frames.append(self.last)
            self._next_t += 1.0 / self.fps

    @property
    def cut_at_s(self) -> float | None:
        """The simulated time the GIF ends at when max_frames cut it short, else None."""
        if self.frames and self.last is not None and self.last[0] > self.frames[-1][0] + 1.0 / self.fps + 1e-9:
            return self.frames[-1][0]
        return None

    def render(self, width: int = 400, height: int = 300) -> list[np.ndarray]:
        """The kept frames as RGB images (height, width, 3)."""
        if self.model is None or not self.frames:
            return []
        data = mujoco.MjData(self.model)
        try:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
        except mujoco.FatalError as e:
            raise RuntimeError(f"offscreen rendering failed ({e}); on a machine with no display set MUJOCO_GL=egl "
                               "(or osmesa) before mujoco is first imported (importing sim does that)") from None
        try:
            out = []
            for _, qpos in self.frames:
                data.qpos[:] = qpos
                mujoco.mj_forward(self.model, data)
                renderer.update_scene(data, camera="track")
                out.append(renderer.render().copy())
            return out
        finally:
            renderer.close()

    def write(self, path: str | Path, width: int = 400, height: int = 300) -> Path:
        """An animated GIF of every frame, or (.png) a picture of the last one."""
        from PIL import Image

        p = check_path(path)
        if p.suffix.lower() == ".png":
            self.frames = [self.last] if self.last is not None else []
        images = [Image.fromarray(f) for f in self.render(width, height)]
        if not images:
            raise ValueError("no frames to write: the world never stepped")
        p.parent.mkdir(parents=True, exist_ok=True)
        if p.suffix.lower() == ".png":
            images[0].save(p)
        else:
            images[0].save(p, save_all=True, append_images=images[1:], duration=int(round(1000 / self.fps)), loop=0, optimize=True)
        return p
