"""The floor of quadarm: what every part stands on and which imports nothing else of ours.

- `spec`: the robot specification: the description (`robots/seed.toml`) and its calibration files,
  read and checked once into typed parts, every default and every derived number in one place
- `messages`: every bus message and topic, defined once
- `bus`: sessions (plain or locked) and the small node base every node is
- `secure`: the locked bus's profile: identities, access list, client and router configs
- `transforms`: rotations (matrices, quaternions, roll-pitch-yaw), angle wrapping, the convex hull
"""

from importlib import metadata

try:
    __version__ = metadata.version("quadarm")
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0.0.0+source"
