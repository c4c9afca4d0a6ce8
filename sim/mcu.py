"""The physics world driven by the leg firmware in simavr (``quadarm walk --world mujoco --mcu sim``).

One clock. The four harnesses run with ``--lockstep`` (`bridge.sim`): their simulated time moves
only when `McuWorld.tick` lets it, one tick (``tick_s``, the planner's period) at a time, and
the world then steps the same tick. At the end of every tick the world's time and each board's
are the same (to a CPU cycle). A tick:

1. the board named in ``[imu]`` gets its MPU-6050's data: MuJoCo's accelerometer and gyro on
   the body's ``imu`` site at the tick's start (in the chip's axes), with the description's bias
   and noise and as counts at the firmware's ranges (`sim.imu.SimulatedChip.measure`, the same
   call the virtual path's frames use). The chip holds them through the tick: a sample the
   firmware reads is at most one tick old;
2. each board runs the tick (the bridges' bytes written meanwhile reach its UART in the tick
   after they were written); the pulses it produced are collected from the harness's lines;
3. the world steps through the tick, each pulse applied from the first physics step at or after
   its rising edge: a leg's latest three widths are the command of its `PhysicsServos` (the
   servo's own rated-speed ramp, as on every path into the world); a leg whose three pins the
   harness says stopped (no pulse for three frames) goes limp. Until a leg's firmware first
   pulses, its servos hold the stance the world starts in, as the world's servos do before
   their first command.

The ticks are paced to the wall clock (`start`): never ahead of it, and when the machine cannot
keep up they run as fast as they can and do not catch up (``rtf`` is how fast the clock went).
The planner and the bridges keep the wall clock, as on a robot: the commands they send per
second of wall time arrive per ``rtf`` seconds of the boards' and the world's time.
"""

from __future__ import annotations

import math
import threading
import time

from core.messages import LEGS

from .world import World

LATE_S = 0.2  # behind the wall clock by more than this, the clock stops trying to catch up


class McuWorldError(RuntimeError):
    """A simulated board stopped answering the clock."""


class McuWorld:
    """A `World` and the four `bridge.sim.SimLeg` boards (started with ``--lockstep``) on one
    clock. ``on_tick()`` runs after each tick, on the clock's thread."""

    def __init__(self, world: World, sims: dict, tick_s: float, answer_s: float = 10.0):
        self.world = world
        self.sims = sims
        self.tick_s = float(tick_s)
        self.n_steps = world.steps_for(self.tick_s)
        self.answer_s = answer_s
        robot = world.robot
        self.pins = {n: [j.pin for j in robot.legs[n].servos.joints] for n in LEGS}
        world.sample_imu = False  # the firmware's frames from the chip fed here are the body's IMU now: none of the world's own
        imu = robot.spec.imu
        self.chip = sims[imu.leg] if imu is not None else None
        self.width: dict[str, dict[int, float]] = {n: {} for n in LEGS}  # pin -> latest pulse us (none: not pulsing)
        self.commands = {n: 0 for n in LEGS}
        self.ticks = 0
        self.wall_s = 0.0
        self.boards_s = self.world_s = 0.0  # wall time waiting for the boards' ticks, stepping the world
        self.error: str | None = None
        self.on_tick = None
        for s in sims.values():
            s.feed = []  # from now on the harness's pulse lines are kept for the ticks
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def time_s(self) -> float:
        return self.world.time_s

    @property
    def rtf(self) -> float:
        """Simulated seconds per wall-clock second since `start`."""
        return self.ticks * self.tick_s / self.wall_s if self.wall_s > 0 else math.nan

    def tick(self) -> None:
        """One tick of the boards and the world (see the module's docstring)."""
        w = self.world
        t0 = w.time_s
        t1 = t0 + self.tick_s
        wall0 = time.perf_counter()
        if self.chip is not None:
            self.chip.set_imu_counts(*w.imu_chip.measure(*w.imu_sensors()))
        for s in self.sims.values():
            s.run_to(t1 * 1e3)
        for n, s in self.sims.items():
            if not s.wait_at(t1 * 1e3, self.answer_s):
                code = s.proc.poll() if s.proc is not None else None
                raise McuWorldError(f"the simulated MCU of leg {n} did not reach {t1:.3f} s simulated in "
                                    f"{self.answer_s:g} s" + (f": its harness exited with {code}" if code is not None else ""))
        wall1 = time.perf_counter()
        events = [(d["t_ms"] * 1e-3, n, d) for n, s in self.sims.items() for d in s.take_feed()]
        events.sort(key=lambda e: e[0])
        dt = w.timestep_s
        done = 0
        for t, leg, d in events:
            # the first physics step that starts at or after the edge (a pulse that rose in the
            # last tick and fell in this one: now)
            k = min(max(math.ceil((t - t0) / dt - 1e-6), done), self.n_steps)
            if k > done:
                w.step((k - done) * dt)
                done = k
            self._apply(leg, d)
        if done < self.n_steps:
            w.step((self.n_steps - done) * dt)
        self.ticks += 1
        self.boards_s += wall1 - wall0
        self.world_s += time.perf_counter() - wall1

    def _apply(self, leg: str, d: dict) -> None:
        widths = self.width[leg]
        servos = self.world.servos[leg]
        if d.get("event") == "stopped":
            widths.pop(d["pin"], None)
            if not widths and not servos.limp:
                servos.relax()
            return
        widths[d["pin"]] = d["pulse_us"]
        if len(widths) == 3:
            self.commands[leg] += 1
            servos.command(tuple(widths[p] for p in self.pins[leg]), self.commands[leg])

    # -- the clock's thread ----------------------------------------------------------------

    def start(self) -> "McuWorld":
        self._thread = threading.Thread(target=self._run, name="sim-mcu-clock", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        wall0 = time.monotonic()
        base_wall, base_sim = wall0, self.world.time_s
        try:
            while not self._stop.is_set():
                self.tick()
                now = time.monotonic()
                self.wall_s = now - wall0
                if self.on_tick is not None:
                    self.on_tick()
                ahead = (self.world.time_s - base_sim) - (time.monotonic() - base_wall)
                if ahead > 0:
                    self._stop.wait(ahead)
                elif ahead < -LATE_S:  # too slow for real time: do not try to catch up
                    base_wall, base_sim = time.monotonic(), self.world.time_s
        except Exception as e:  # a board gone: the world stands still, and says why
            self.error = str(e)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.answer_s + 2)
        for s in self.sims.values():
            s.feed = None
