"""quadarm: open software for four-legged robots built from hobby servos.

This package holds what the parts share: the robot description loader, the command line
and (later) the bus message definitions. It imports none of the parts at import time.
"""

__version__ = "0.1.0"
