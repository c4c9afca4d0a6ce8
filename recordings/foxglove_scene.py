"""The robot in 3D for Foxglove, with Foxglove's own schemas (the foxglove-sdk's types, protobuf),
the same channels live (`recordings.foxglove_view`, ``quadarm view --foxglove``) and in every
recording (`recordings.recorder.Foxglove3D`: made from its bus channels when it closes, or while
recording on a laptop), so that Foxglove shows the robot walking with no set-up:

- ``foxglove/transforms`` (foxglove.FrameTransforms): ``world`` -> ``base_link`` (the body pose of
  each foot targets message), ``{leg}_base`` -> ``{leg}_link1..3`` (each servo command's joint
  angles through the leg's chain), and the fixed ones (the mounts, the feet) with the robot.
- ``foxglove/robot`` (foxglove.SceneUpdate): the body box in ``base_link``, each link in its own
  frame (frame-locked: it moves with its transform), the feet; repeated every second.
- ``foxglove/scene`` (foxglove.SceneUpdate), from the foot targets, at most ~30 times a second:
  the four targets (body frame), the support polygon and the mass centre on the ground (world).
- ``foxglove/events`` (foxglove.Log): quadarm/events, for Foxglove's Log panel.

Everything 3D comes from `recordings.scene` (the one computation the rerun view draws too), in
metres (Foxglove's unit; the bus's millimetres are divided by 1000 here and only here).
"""

from __future__ import annotations

from collections import Counter

import foxglove
import foxglove.messages as fm
import numpy as np

from core import messages as m
from core.messages import LEGS
from core.transforms import matrix_quaternions, rpy_quaternions
from recordings.scene import BODY_COLOR, COM_COLOR, LEG_COLORS, LEG_FRAMES, SUPPORT_COLOR, RobotScene, frame_name

MM = 1e-3  # Foxglove's unit is the metre: metres per millimetre

TRANSFORMS = "foxglove/transforms"
ROBOT = "foxglove/robot"
SCENE = "foxglove/scene"
LOG = "foxglove/events"
TOPICS = {TRANSFORMS: fm.FrameTransforms, ROBOT: fm.SceneUpdate, SCENE: fm.SceneUpdate, LOG: fm.Log}
ROBOT_PERIOD_NS = 1_000_000_000  # the robot (its shapes, its fixed transforms) again every second
SCENE_PERIOD_NS = 33_000_000  # foxglove/scene at most ~30 times a second (the planner ticks at 100 Hz; the body's transform keeps every tick)
WORLD_FRAME, BODY_FRAME = "world", "base_link"
_SOURCE_TOPICS = (m.GAIT_TARGETS, m.LEG_SERVO, m.EVENTS)  # the topics the 3D channels and the log come from
_SOURCES = frozenset(map(id, _SOURCE_TOPICS))
_LEVELS = {"info": fm.LogLevel.Info, "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}


def _stamp(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _color(rgb, a: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)


_UNROTATED = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def _pose(xyz=(0.0, 0.0, 0.0)) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=_UNROTATED)


def _transform(ts: fm.Timestamp, parent: str, child: str, xyz, q) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _sphere(xyz, size: fm.Vector3, color: fm.Color) -> fm.SpherePrimitive:
    return fm.SpherePrimitive(pose=_pose(xyz), size=size, color=color)


def _ball(diameter_m: float) -> fm.Vector3:
    return fm.Vector3(x=diameter_m, y=diameter_m, z=diameter_m)


class FoxgloveScene:
    """Bus messages -> Foxglove 3D messages. `encode` takes (key, payload, log time ns) samples and
    returns (topic, protobuf bytes, log time ns); malformed payloads are counted and skipped.
    ``frames``: a prefix of every frame id (``rex/``: ``rex/world``, ``rex/base_link``, ...), so
    that several robots' transforms can share one recording."""

    def __init__(self, robot, scene_period_ns: int = SCENE_PERIOD_NS, frames: str = ""):
        self.robot = robot
        self.world_frame, self.body_frame = frames + WORLD_FRAME, frames + BODY_FRAME
        self._frames = frames
        self.scene = RobotScene(robot)
        self.scene_period_ns = scene_period_ns
        self.malformed: Counter[str] = Counter()
        self._scene_due = 0
        self._colors = {n: _color(LEG_COLORS[n]) for n in LEGS}
        for topic in _SOURCE_TOPICS:  # their decoders now, before a live batch needs them
            m.decoder(topic.type)
        # the fixed transforms: base_link <- {leg}_base (the mount), {leg}_link3 <- {leg}_foot;
        # per leg, its three joints' (parent frame, child frame, translation): the angles turn them only
        self._fixed = []
        self._joints: dict[str, list] = {}
        for n, links in self.scene.legs.items():
            names = [self.frame(n, f) for f in LEG_FRAMES[:4]]
            self._joints[n] = [(names[k], names[k + 1], fm.Vector3(x=v[0], y=v[1], z=v[2]))
                               for k, v in enumerate((links.joint_xyz * MM).tolist())]
            zero = links.local(np.zeros((1, 3)))[0]
            for k in (0, len(LEG_FRAMES) - 1):
                parent = self.body_frame if k == 0 else self.frame(n, LEG_FRAMES[k - 1])
                self._fixed.append((parent, self.frame(n, LEG_FRAMES[k]), (zero[k, :3, 3] * MM).tolist(),
                                    matrix_quaternions(zero[k, :3, :3]).tolist()))

    def frame(self, leg: str, part: str) -> str:
        return self._frames + frame_name(leg, part)

    @staticmethod
    def schemas() -> dict[str, foxglove.Schema]:
        """The Foxglove schema of each 3D topic (protobuf, from the SDK)."""
        return {topic: type_.get_schema() for topic, type_ in TOPICS.items()}

    def wants(self, key: str) -> bool:
        """Whether `encode` uses messages of this key (the targets, the servo commands, the events)."""
        return id(m.topic_and_leg(key)[0]) in _SOURCES

    # -- the robot itself ----------------------------------------------------------------------

    def robot_messages(self, t_ns: int) -> list[tuple[str, bytes, int]]:
        """The robot's shapes (each in its own frame) and its fixed transforms, stamped t_ns."""
        ts = _stamp(t_ns)
        b = self.robot.body
        entities = [fm.SceneEntity(timestamp=ts, frame_id=self.body_frame, id="body", frame_locked=True, cubes=[fm.CubePrimitive(
            pose=_pose((b.box_center_mm * MM).tolist()), size=fm.Vector3(x=b.size_mm[0] * MM, y=b.size_mm[1] * MM, z=b.size_mm[2] * MM),
            color=_color(BODY_COLOR))])]
        for n, links in self.scene.legs.items():
            width = 2 * links.link_radius_mm * MM
            for k, frame in enumerate(LEG_FRAMES):
                segs = links.segments[k]
                if segs:
                    points = [fm.Point3(x=p[0] * MM, y=p[1] * MM, z=p[2] * MM) for seg in segs for p in seg]
                    lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, pose=_pose(), thickness=width, points=points,
                                              color=self._colors[n])]
                    entities.append(fm.SceneEntity(timestamp=ts, frame_id=self.frame(n, frame), id=f"{n}/{frame}", frame_locked=True,
                                                   lines=lines))
            entities.append(fm.SceneEntity(timestamp=ts, frame_id=self.frame(n, "foot"), id=f"{n}/foot", frame_locked=True,
                                           spheres=[_sphere((0.0, 0.0, 0.0), _ball(1.5 * width), self._colors[n])]))
        fixed = fm.FrameTransforms(transforms=[_transform(ts, *f) for f in self._fixed])
        return [(ROBOT, fm.SceneUpdate(entities=entities).encode(), t_ns), (TRANSFORMS, fixed.encode(), t_ns)]

    # -- messages --------------------------------------------------------------------------------

    def encode(self, samples) -> list[tuple[str, bytes, int]]:
        servo: dict[str, tuple[list[int], list, list[int]]] = {n: ([], [], []) for n in LEGS}  # log times, angles, targets seq
        targets: tuple[list[int], list[m.FootTargets]] = ([], [])
        out: list[tuple[str, bytes, int]] = []
        for key, payload, t in samples:
            topic, leg = m.topic_and_leg(key)
            if id(topic) not in _SOURCES:
                continue
            try:
                msg = m.decode(payload, topic.type)
            except m.DecodeError:
                self.malformed[key] += 1
                continue
            if topic is m.LEG_SERVO:
                servo[leg][0].append(t)
                servo[leg][1].append(msg.joint_rad)
                servo[leg][2].append(msg.targets_seq)
            elif topic is m.GAIT_TARGETS:
                targets[0].append(t)
                targets[1].append(msg)
            else:
                out.append((LOG, fm.Log(timestamp=_stamp(t), level=_LEVELS.get(msg.level, fm.LogLevel.Info),
                                           message=f"[{msg.kind}] {msg.message}", name=msg.source).encode(), t))
        # one FrameTransforms per planner tick: the body's and the legs' answers to that tick's
        # targets, each transform stamped with its own message's log time, the message with the last
        ticks: dict[int, list] = {}
        for n, (times, q, seqs) in servo.items():
            if times:
                self._legs(n, times, np.array(q, dtype=float), seqs, ticks)
        if targets[0]:
            out += self._bodies(*targets, ticks)
        out += [(TRANSFORMS, fm.FrameTransforms(transforms=tfs).encode(), t) for t, tfs in ticks.values()]
        return out

    @staticmethod
    def _tick(ticks: dict[int, list], seq: int, t: int) -> list:
        tick = ticks.get(seq)
        if tick is None:
            tick = ticks[seq] = [t, []]
        tick[0] = max(tick[0], t)
        return tick[1]

    def _legs(self, leg: str, times: list[int], q: np.ndarray, seqs: list[int], ticks: dict[int, list]) -> None:
        # the three joints' frames (the mount and the foot are fixed): their translations do not
        # move, their rotations are the joints' turns (quaternions, no matrices: this runs for
        # every servo command a recording has)
        quat = self.scene.legs[leg].joint_quaternions(q).tolist()
        joints = self._joints[leg]
        for i, t in enumerate(times):
            ts = _stamp(t)
            self._tick(ticks, seqs[i], t).extend(
                fm.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child, translation=xyz,
                                  rotation=fm.Quaternion(x=r[0], y=r[1], z=r[2], w=r[3]))
                for (parent, child, xyz), r in zip(joints, quat[i]))

    def _bodies(self, times: list[int], msgs: list[m.FootTargets], ticks: dict[int, list]) -> list[tuple[str, bytes, int]]:
        # the body's transform every tick; the scene (targets, support polygon) only on the ticks it is due
        rpy = np.array([msg.body_rpy for msg in msgs], dtype=float).reshape(-1, 3)
        quat = rpy_quaternions(rpy).tolist()
        due = []
        for i, t in enumerate(times):
            xyz = msgs[i].body_xyz
            self._tick(ticks, msgs[i].seq, t).append(
                _transform(_stamp(t), self.world_frame, self.body_frame, (xyz[0] * MM, xyz[1] * MM, xyz[2] * MM), quat[i]))
            if t >= self._scene_due:
                self._scene_due = t + self.scene_period_ns
                due.append(i)
        if not due:
            return []
        times, msgs = [times[i] for i in due], [msgs[i] for i in due]
        body = self.scene.body(msgs)
        targets, support, com = (body.targets * MM).tolist(), (body.support * MM).tolist(), (body.com * MM).tolist()
        white, green, red = _color((255, 255, 255)), _color(SUPPORT_COLOR), _color(COM_COLOR)
        target_size, com_size = _ball(0.006), _ball(0.008)
        out = []
        for i, t in enumerate(times):
            ts = _stamp(t)
            ring = [fm.Point3(x=p[0], y=p[1], z=p[2]) for p in support[i]]
            entities = [
                fm.SceneEntity(timestamp=ts, frame_id=self.body_frame, id="targets", frame_locked=True,
                               spheres=[_sphere(p, target_size, white) for p in targets[i]]),
                fm.SceneEntity(timestamp=ts, frame_id=self.world_frame, id="support",
                               lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.002,
                                                       points=ring, color=green)],
                               spheres=[_sphere(com[i], com_size, red)]),
            ]
            out.append((SCENE, fm.SceneUpdate(entities=entities).encode(), t))
        return out
