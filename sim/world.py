"""The physics world: the robot's MuJoCo model stepping in simulated time, driven by pulses.

A `World` holds one model and its state. Its twelve servos are four `PhysicsServos`, one per
leg, each a bridge backend (``.name``, ``.command(pulse_us, seq)``, ``.driven()``,
``.acked_seq``) that `bridge.node.BridgeNode` can drive like the virtual servos. It *is* the
virtual servo set (`bridge.virtual.VirtualServos`: the same pulse clamping, the same refusal
of a malformed command, the same rated-speed ramp) running on the world's simulated clock; the
pulse it drives becomes a joint angle through the leg's own `leg.servo.ServoMap` (calibration
trims included), and that angle is the target of the joint's position actuator.

Ground truth (`World.state`): the body pose in the world (mm, rad; z up, x forward at the
start), its velocity, each foot's contact and slip (the speed of the foot's material point at
the contact, not of the sphere's centre), the joint torques and which servos are at their
stall torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from bridge.virtual import VirtualServos
from gait import support
from core.messages import LEGS
from core.transforms import matrix_to_rpy

from .imu import SimulatedChip
from .model import SimParams, build, stance_angles

SATURATED = 0.98  # an actuator at this fraction of its stall torque counts as saturated


class PhysicsServos(VirtualServos):
    """One leg's three servos in a `World` (a bridge backend)."""

    name = "mujoco"

    def __init__(self, world: "World", leg: str):
        k = world.robot.legs[leg]
        v = VirtualServos.for_leg(k)
        super().__init__(v.lo, v.hi, v.rate, clock=lambda: world.time_s)
        self.leg = leg
        self.servos = k.servos
        self.commands = 0
        self.listener = None  # called with the leg after each accepted command (the world node waits on it)
        self.limp = False  # relaxed: no torque until the next command
        self.limp_at_s: float | None = None  # the world's time when it last went limp
        self.world_clock = lambda: world.time_s
        # powered up holding the stance the world starts in (the seq of no command: -1)
        super().command(k.pulse_us(world.q0[leg]), -1)
        self.acked_seq = -1

    def relax(self) -> None:
        """Limp: the position servos push no more (the world sets their targets where the joints are)."""
        super().relax()
        self.limp = True
        self.limp_at_s = self.world_clock()

    def command(self, pulse_us, seq: int) -> bool:
        ok = super().command(pulse_us, seq)
        if ok:
            self.limp = False
            self.commands += 1
            if self.listener is not None:
                self.listener(self.leg)
        return ok

    def joint_targets(self, ahead_s: np.ndarray) -> np.ndarray:
        """The joint angles (n, 3) rad the servos will drive at ahead_s (n,) seconds from now
        if no new command comes: `VirtualServos`' rated-speed ramp, evaluated for a batch of
        physics steps at once."""
        with self._lock:
            self._advance()
            pulse = self.ramp(np.asarray(ahead_s, dtype=float)[:, None])
        return self.servos.joint_rad(self.servos.servo_deg_from_pulse(pulse))


@dataclass
class FootTruth:
    contact: bool
    slip_mm_s: float  # horizontal speed of the foot at its contact point (0 without contact)
    xyz_mm: np.ndarray  # the tip (the centre of the foot sphere), world


@dataclass
class Truth:
    t_s: float
    body_xyz_mm: np.ndarray
    body_rpy_rad: np.ndarray
    body_vel_mm_s: np.ndarray  # world frame
    body_rate_rad_s: np.ndarray  # body frame
    com_xyz_mm: np.ndarray  # the whole robot's mass centre, world
    feet: dict[str, FootTruth]
    torque_nm: np.ndarray  # (4, 3): per leg, per joint (t1, t2, t3), the last step's
    saturated: np.ndarray  # (4, 3) bool: at the stall torque at any step since the last state
    other_contact: list[str]  # robot geoms other than the feet touching the floor

    @property
    def support_margin_mm(self) -> float:
        """Static margin of the measured mass centre in the polygon of the feet in contact."""
        xy = np.array([f.xyz_mm[:2] for f in self.feet.values() if f.contact])
        return support.margin(xy, self.com_xyz_mm[:2]) if len(xy) else -math.inf


class World:
    """The robot on a flat floor (tilted by ``slope_rad``, rising towards ``slope_yaw_rad``
    from the robot's start heading: `sim.model.floor_rotation`). ``step(dt_s)`` advances simulated time; the servos of
    ``servos[leg]`` take the commands. With an ``[imu]`` in the description, ``take_imu()``
    gives the IMU frames sampled since the last call (``rate_hz`` of simulated time, noise from
    the generator seeded with ``imu_seed``). With ``sample_imu`` set False it samples none: the
    chip's measurements are then taken through ``imu_chip`` and `imu_sensors` (`sim.mcu` feeds
    them to simavr's MPU-6050, and the firmware's frames are the only ones)."""

    def __init__(self, robot, params: SimParams | None = None, imu_seed: int = 0, slope_rad: float = 0.0,
                 slope_yaw_rad: float = 0.0):
        self.robot = robot
        self.params = params or SimParams.from_robot(robot)
        self.slope_rad, self.slope_yaw_rad = float(slope_rad), float(slope_yaw_rad)
        self.model = build(robot, self.params, slope_rad, slope_yaw_rad)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("stance").id)
        mujoco.mj_forward(self.model, self.data)
        self.q0 = stance_angles(robot)
        self.time_s = 0.0
        self.servos = {n: PhysicsServos(self, n) for n in LEGS}
        m = self.model
        self._body = m.body("body").id
        self._floor = m.geom("floor").id
        self._foot_geom = {m.geom(f"{n}_foot").id: n for n in LEGS}
        self._foot_body = {n: int(m.geom_bodyid[m.geom(f"{n}_foot").id]) for n in LEGS}
        self._foot_site = {n: m.site(f"{n}_foot").id for n in LEGS}
        self._act = np.array([[m.actuator(f"{n}_{j}").id for j in ("t1", "t2", "t3")] for n in LEGS])
        self._qadr = np.array([[m.jnt_qposadr[m.joint(f"{n}_{j}").id] for j in ("t1", "t2", "t3")] for n in LEGS])
        self._stall = self.params.servo.stall_torque_nm
        self._sat = np.zeros((4, 3), dtype=bool)
        self._jac = np.zeros((3, m.nv))
        self.steps = 0
        spec = robot.spec.imu
        self.imu_chip = SimulatedChip(spec, imu_seed) if spec is not None else None
        self.sample_imu = spec is not None
        if spec is not None:
            self._imu_adr = (int(m.sensor_adr[m.sensor("imu_accel").id]), int(m.sensor_adr[m.sensor("imu_gyro").id]))
            self._imu_period_s = 1.0 / spec.rate_hz
            self._imu_next_s = self._imu_period_s
        self._imu_frames: list = []
        self._push: tuple[np.ndarray, float] | None = None  # (force N and torque N m, world frame; until time_s)

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    def steps_for(self, dt_s: float) -> int:
        """The number of physics steps in dt_s seconds. dt_s must be a whole number of steps
        (at least one): the world's clock is the planner's, and a tick rounded to the nearest
        step would run simulated time ahead of it or behind (10.5 ms a 10 ms tick at 1.5 ms)."""
        n = int(round(dt_s / self.timestep_s))
        if n < 1 or abs(n * self.timestep_s - dt_s) > 1e-9 * max(1.0, dt_s):
            raise ValueError(f"a tick of {dt_s * 1e3:g} ms is not a whole number of the world's {self.timestep_s * 1e3:g} ms "
                             "physics steps: choose a planner rate and a [physics] timestep_s that divide")
        return n

    def step(self, dt_s: float) -> None:
        """Advance simulated time by dt_s (a whole number of physics steps, at least one)."""
        n = self.steps_for(dt_s)
        m, d = self.model, self.data
        act = self._act
        # the servos' targets over the coming steps (a command that arrives meanwhile applies
        # from the next call: the world steps one planner tick at a time)
        ahead = self.timestep_s * np.arange(n)
        ctrl = np.zeros((n, m.nu))
        limp = [i for i, leg in enumerate(LEGS) if self.servos[leg].limp]
        for i, leg in enumerate(LEGS):
            if i not in limp:
                ctrl[:, act[i]] = self.servos[leg].joint_targets(ahead)
        for k in range(n):
            if self._push is not None:
                w, until = self._push
                d.xfrc_applied[self._body] = w if self.time_s < until else 0.0
                if self.time_s >= until:
                    self._push = None
            for i in limp:  # a limp servo's actuator aims where its joint is: no force but the joint's own damping
                ctrl[k, act[i]] = d.qpos[self._qadr[i]]
            d.ctrl[:] = ctrl[k]
            mujoco.mj_step(m, d)
            self.time_s += self.timestep_s
            self.steps += 1
            self._sat |= np.abs(d.actuator_force[act]) >= SATURATED * self._stall
            if self.sample_imu and self.time_s >= self._imu_next_s - 1e-9:
                self._imu_next_s += self._imu_period_s
                a, g = self._imu_adr
                self._imu_frames.append(self.imu_chip.frame(d.sensordata[a:a + 3], d.sensordata[g:g + 3], self.time_s))

    def push(self, force_n=(0.0, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0), duration_s: float = 0.1) -> None:
        """A push on the body (at its origin, world frame) for the next duration_s of simulated time."""
        w = np.concatenate([np.asarray(force_n, dtype=float), np.asarray(torque_nm, dtype=float)])
        if w.shape != (6,) or not np.isfinite(w).all() or not duration_s > 0:
            raise ValueError(f"a push is three forces (N), three torques (N m) and a positive duration, got {force_n}, "
                             f"{torque_nm}, {duration_s}")
        self._push = (w, self.time_s + duration_s)

    def imu_sensors(self) -> tuple[np.ndarray, np.ndarray]:
        """What MuJoCo's accelerometer (m/s^2) and gyro (rad/s) on the ``imu`` site measure now,
        in the chip's axes, without noise."""
        a, g = self._imu_adr
        return self.data.sensordata[a:a + 3].copy(), self.data.sensordata[g:g + 3].copy()

    def take_imu(self) -> list:
        """The IMU frames (`bridge.protocol.Imu`, the chip's axes) sampled since the last call."""
        frames, self._imu_frames = self._imu_frames, []
        return frames

    def state(self) -> Truth:
        """Ground truth now; the saturation flags cover the steps since the last call."""
        m, d = self.model, self.data
        pos = d.xpos[self._body] * 1e3
        R = d.xmat[self._body].reshape(3, 3)
        qvel = d.qvel
        feet = {n: FootTruth(False, 0.0, d.site_xpos[self._foot_site[n]] * 1e3) for n in LEGS}
        other = []
        for c in d.contact[: d.ncon]:
            g = c.geom1 if c.geom2 == self._floor else (c.geom2 if c.geom1 == self._floor else -1)
            if g < 0:
                continue
            leg = self._foot_geom.get(int(g))
            if leg is None:
                other.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom {int(g)}")
                continue
            mujoco.mj_jac(m, d, self._jac, None, c.pos, self._foot_body[leg])
            v = self._jac @ qvel
            feet[leg].contact = True
            feet[leg].slip_mm_s = float(math.hypot(v[0], v[1]) * 1e3)
        sat, self._sat = self._sat, np.zeros((4, 3), dtype=bool)
        return Truth(
            t_s=self.time_s, body_xyz_mm=pos.copy(), body_rpy_rad=np.array(matrix_to_rpy(R)),
            body_vel_mm_s=qvel[0:3] * 1e3, body_rate_rad_s=qvel[3:6].copy(),
            com_xyz_mm=d.subtree_com[self._body] * 1e3, feet=feet,
            torque_nm=d.actuator_force[self._act].copy(), saturated=sat, other_contact=sorted(set(other)),
        )
