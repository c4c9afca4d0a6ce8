"""quadarm, the application: the roof that composes the parts and that nothing imports.

- `cli`: the `quadarm` command, one module per command group
- `launch`: the launchers that put nodes on sessions (one process or many)
- `teleop`: driving the robot from a keyboard
"""

from core import __version__

__all__ = ["__version__"]
