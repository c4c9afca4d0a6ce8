"""The robot in a physics world (MuJoCo): see README.md."""

import os

# offscreen rendering on a machine with no display (docs/physics.md: EGL works out of the
# box); must be set before mujoco is imported. A user with a screen may set MUJOCO_GL=glfw.
os.environ.setdefault("MUJOCO_GL", "egl")
