"""The gait planner: four legs and time. `gait.planner` is the pure step function; `gait.node`
runs it on the bus."""
