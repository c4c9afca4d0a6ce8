"""The per-leg bridge: from the bus to that leg's servos (a virtual servo in-process, or a
microcontroller over a serial line)."""
