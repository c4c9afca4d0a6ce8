"""quadarm on ROS 2: one node on both buses (``quadarm ros2``, the extra ``quadarm[ros2]``).

From the quadarm bus to ROS 2 (names relative to the robot's ROS namespace: robot ``a`` is ``/a``):

- ``joint_states`` (sensor_msgs/JointState): the URDF's twelve joints (``fl_t1`` .. ``rr_t3``),
  in radians, exactly what the leg nodes commanded: one message per planner tick, once all four
  legs have answered that tick's targets (``quadarm/leg/*/servo``). While the legs hold (an
  estop, a halt) it goes on at the planner's rate with the positions they hold; while one leg
  refuses its targets and the others go on, at a tenth of it or less.
- ``robot_description`` (std_msgs/String, reliable, transient local: a late subscriber gets it):
  the URDF that ``quadarm urdf`` writes.
- ``odom`` (nav_msgs/Odometry): the planner's odometry (``quadarm/gait/targets``: where it
  believes the body is), frame ``odom`` to ``base_link``, with the velocity it commands in the
  body frame; one per planner tick.
- the bus's events (``quadarm/events``) on ``/rosout`` through the node's logger, at their level.
- ``imu`` (sensor_msgs/Imu), when the bus has the IMU topic (``quadarm/imu``): each good sample's
  acceleration (m/s^2) and angular rate (rad/s) in the body frame (``base_link``); no orientation
  (its covariance -1, ROS's "not given").

From ROS 2 to the quadarm bus:

- ``cmd_vel`` (geometry_msgs/Twist, m/s and rad/s, body frame: x forward, y left, yaw to the
  left): each message becomes one velocity command (mm/s) with the bus's lease, so when
  ``cmd_vel`` stops the robot comes to a stand within the robot's ``command_lease_s``, as it
  does when teleop goes quiet. The gait is the ROS parameter ``gait`` (crawl, trot, stand).
- services ``estop`` and ``estop_release`` (std_srvs/Trigger): the bus's estop and its release.
  On the locked bus the node runs as its own identity (``ros2``, ``ROBOT/ros2`` in a class), which
  has teleop's rights; run as an identity that may not release, ``estop_release`` says so and
  sends nothing.

Frames of a namespaced robot carry its name (``a/odom``, ``a/base_link``), as robot_state_publisher
names them with ``frame_prefix:=a/``.

The ROS 2 wheels find their shared libraries through LD_LIBRARY_PATH, which the dynamic loader
reads only when a process starts: `import_rclpy` sets it and starts the command again when
rclpy cannot load without it (the wheels' own start-up hook does the same in a virtual
environment, but not for an install elsewhere). Nothing here imports rclpy at module level:
this module loads without the extra.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import threading
import time
from pathlib import Path

from core import messages as m
from core.bus import ESTOP_GAP_S, ESTOP_SENDS, Node, namespace_of, robot_name
from core.spec import JOINTS
from core.transforms import rpy_quaternions
from quadarm.roster import Hearers, nobody_hears

NODE_NAME = "quadarm"  # the ROS node: /quadarm, /a/quadarm for robot a
BUS_NAME = "ros2"  # its name on the quadarm bus (liveliness quadarm/alive/ros2), and its identity on the locked bus
EXTRA = "quadarm[ros2]"
INSTALL_HINT = "install it with `scripts/setup --ros2` (or `make ros2`; pip: `pip install 'quadarm[ros2]'`)"
_REEXEC = "QUADARM_ROS2_ENV"  # set in the environment of the command started again with the libraries' path
# /joint_states between complete sets of servo commands, the positions the legs hold now: after
# HOLD_TICKS planner ticks with no servo command at all, the legs' last ones answering one targets
# message (every leg holds: an estop, a halt), and after STRAY_TICKS ticks without a complete set
# (legs that hold at different ticks, or one that refuses its targets while the others go on);
# a set that is only late (its commands still coming in on a loaded machine) is waited for
HOLD_TICKS = 3
STRAY_TICKS = 50
MM = 1e-3  # metres per millimetre
MAX_DOMAIN = 232  # the highest ROS_DOMAIN_ID whose ports Fast DDS can compute on Linux


class RosUnavailable(RuntimeError):
    """ROS 2's Python client is not installed, or does not load here."""


def joint_names() -> list[str]:
    """The URDF's revolute joints in the order of /joint_states (`sim.urdf` names them).

    >>> joint_names()[:4]
    ['fl_t1', 'fl_t2', 'fl_t3', 'fr_t1']
    """
    return [f"{leg}_{j}" for leg in m.LEGS for j in JOINTS]


def library_dirs(site: Path) -> list[str]:
    """Where the ROS 2 wheels installed in ``site`` (a site-packages folder) keep their shared
    libraries: the environment's ``lib`` (the wheels' data, beside ``lib/pythonX.Y``) and each
    wheel's own ``ros_*.libs``."""
    base = site.parents[2] if site.parent.name.startswith("python") else site.parent
    return [str(base / "lib"), *sorted(str(p) for p in site.glob("ros_*.libs") if p.is_dir())]


def import_rclpy():
    """rclpy, loaded; when its libraries are not on the loader's path yet, this command is started
    again (same arguments, same process id) with LD_LIBRARY_PATH set. Raises RosUnavailable with
    what to do when the extra is missing or ROS 2 cannot load."""
    if importlib.util.find_spec("rclpy") is None:
        raise RosUnavailable(f"ROS 2 (rclpy) is not installed: quadarm ros2 needs the extra {EXTRA}; {INSTALL_HINT}")
    domain = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and int(domain) <= MAX_DOMAIN):
        raise RosUnavailable(f"ROS_DOMAIN_ID={domain}: a ROS domain is a whole number from 0 to {MAX_DOMAIN} "
                             "(Fast DDS's ports; ROS's default is 0)")
    rmw = os.environ.get("RMW_IMPLEMENTATION")
    if rmw and rmw != "rmw_fastrtps_cpp":
        raise RosUnavailable(f"RMW_IMPLEMENTATION={rmw}: the extra {EXTRA} brings Fast DDS only; unset it or set "
                             "RMW_IMPLEMENTATION=rmw_fastrtps_cpp")
    try:
        import rclpy
        return rclpy
    except ImportError as e:
        if os.environ.get(_REEXEC):
            raise RosUnavailable(f"rclpy is installed but does not load: {e}") from None
        site = Path(importlib.util.find_spec("rclpy").origin).parents[1]
        path = [*library_dirs(site), *filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep))]
        env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(dict.fromkeys(path)), **{_REEXEC: "1"})
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, sys.orig_argv, env)


def ros_namespace(session) -> str:
    """The ROS namespace of the robot a session is: /NAME, or / for the robot with no namespace."""
    ns = namespace_of(session)
    return f"/{ns}" if ns else "/"


class RosNode:
    """The adapter: a quadarm bus node (``ros2``) and a ROS 2 node (``quadarm`` in the robot's
    namespace), each feeding the other. ``urdf`` is what /robot_description carries; ``gait`` the
    parameter's first value; ``release`` None when this node may release the estop, else why not
    (what the service answers); ``ros_args`` are given
    to ROS (``--ros-args -p gait:=crawl``); ``context`` an rclpy context (default: the global one,
    initialised here when it is not)."""

    def __init__(self, session, urdf: str, gait: str = "trot", release: str | None = None,
                 ros_args: list[str] | None = None, context=None):
        rclpy = import_rclpy()
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        if gait not in m.GAITS:
            raise ValueError(f"gait {gait!r}: allowed are {', '.join(m.GAITS)}")
        self._rclpy, self._SetParametersResult = rclpy, SetParametersResult
        self.context = context or rclpy.get_default_context()
        self._owns_context = False
        if not self.context.ok():
            try:
                rclpy.init(args=["quadarm", *(["--ros-args", *ros_args] if ros_args else [])], context=self.context)
            except RuntimeError as e:  # rcl's own refusal (its arguments, its environment), said as it says it
                given = f" with --ros-args {' '.join(ros_args)}" if ros_args else ""
                raise RosUnavailable(f"ROS 2 did not start{given}: {e}") from None
            self._owns_context = True
        self.release_refused = release
        ns = namespace_of(session)
        self.frame_prefix = f"{ns}/" if ns else ""
        self.ros = rclpy.create_node(NODE_NAME, namespace=ros_namespace(session), context=self.context)
        self.log = self.ros.get_logger()
        self.gait = self.ros.declare_parameter(
            "gait", gait, ParameterDescriptor(description="the gait of the velocity commands /cmd_vel becomes",
                                              additional_constraints=f"one of {', '.join(m.GAITS)}")).value
        if self.gait not in m.GAITS:  # given with --ros-args -p gait:=...
            raise ValueError(f"parameter gait {self.gait!r}: allowed are {', '.join(m.GAITS)}")
        self.ros.add_on_set_parameters_callback(self._on_parameters)

        self.bus = Node(session, BUS_NAME)
        self.bus.declare(m.CMD_VELOCITY.key, m.ESTOP_ENGAGE.key, m.ESTOP_RELEASE.key)
        # who hears the estop (the planner, the leg nodes): the service says it, and the log says
        # when one goes or comes back, as teleop does
        self.hearers = Hearers(session, say=self.log.warning)
        self.hearers.watch()
        self.commands = 0  # velocity commands sent to the bus
        self.moving = False  # the last one asked for motion
        self.joint_states = 0  # /joint_states published
        self._lock = threading.Lock()
        self._names = joint_names()
        self._joints: dict[str, tuple[int, tuple[float, float, float]]] = {}  # leg: (targets_seq, joint_rad)
        self._published_seq: int | None = None
        self._ticks_since = 0  # planner ticks since the last /joint_states
        self._quiet_ticks = 0  # planner ticks since the last servo command

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pub_description = self.ros.create_publisher(String, "robot_description", latched)
        self._pub_description.publish(String(data=urdf))
        self._pub_joints = self.ros.create_publisher(JointState, "joint_states", 10)
        self._pub_odom = self.ros.create_publisher(Odometry, "odom", 10)
        self._js = JointState()
        self._js.name = self._names
        self._odom = Odometry()
        self._odom.header.frame_id = self.frame_prefix + "odom"
        self._odom.child_frame_id = self.frame_prefix + "base_link"

        self.ros.create_subscription(Twist, "cmd_vel", self._on_cmd_vel, 10)
        self.ros.create_service(Trigger, "estop", self._on_estop)
        self.ros.create_service(Trigger, "estop_release", self._on_release)

        self.bus.subscribe(m.LEG_SERVO, self._on_servo)
        self.bus.subscribe(m.GAIT_TARGETS, self._on_targets)
        self.bus.subscribe(m.EVENTS, self._on_event)
        imu = getattr(m, "IMU", None)  # quadarm/imu, where the bus has that topic (core.messages)
        if imu is not None:
            from sensor_msgs.msg import Imu

            self._pub_imu = self.ros.create_publisher(Imu, "imu", 10)
            self._imu = Imu()
            self._imu.header.frame_id = self.frame_prefix + "base_link"
            self._imu.orientation_covariance[0] = -1.0
            self.bus.subscribe(imu, self._on_imu)

    # -- ROS to the bus ------------------------------------------------------------------------

    def _on_parameters(self, params):
        for p in params:
            if p.name == "gait":
                if p.value not in m.GAITS:
                    return self._SetParametersResult(successful=False,
                                                     reason=f"gait {p.value!r}: allowed are {', '.join(m.GAITS)}")
        for p in params:
            if p.name == "gait":
                self.gait = p.value
                self.log.info(f"gait {self.gait}: the next /cmd_vel walks in it")
        return self._SetParametersResult(successful=True)

    def _on_cmd_vel(self, msg) -> None:
        v = (msg.linear.x / MM, msg.linear.y / MM, msg.angular.z)
        if not all(math.isfinite(x) for x in v):
            self.log.warning(f"/cmd_vel with a non-finite value ignored: linear {msg.linear}, angular {msg.angular}",
                             throttle_duration_sec=5.0)
            return
        self.bus.publish(m.CMD_VELOCITY.key, m.VelocityCommand(vx=v[0], vy=v[1], yaw_rate=v[2], gait=self.gait))
        self.commands += 1
        self.moving = any(v)

    def stop(self) -> None:
        """A stop now, when the last command asked for motion (this node going away: the robot
        stands at once rather than when the lease runs out)."""
        if self.moving:
            self.bus.publish(m.CMD_VELOCITY.key, m.VelocityCommand(gait=self.gait))
            self.moving = False

    def _on_estop(self, request, response):
        for i in range(ESTOP_SENDS):  # a stop must get through: said as `quadarm estop` says it
            if i:
                time.sleep(ESTOP_GAP_S)
            self.bus.publish(m.ESTOP_ENGAGE.key, m.Estop(source=BUS_NAME, reason="ROS 2 service estop"))
        who = self.hearers.who()
        if who is None:  # sent, but no planner or leg node is alive to hold the legs
            response.success = False
            response.message = "estop sent, but nobody heard it: " + nobody_hears(robot_name(self.hearers.namespace))
            self.log.error(response.message)
            return response
        response.success, response.message = True, f"estop engaged: heard by {who}; every leg holds where it is"
        self.log.warning(f"estop engaged (service estop): heard by {who}")
        return response

    def _on_release(self, request, response):
        if self.release_refused:
            response.success, response.message = False, self.release_refused
            return response
        self.bus.publish(m.ESTOP_RELEASE.key, m.Estop(source=BUS_NAME, reason="ROS 2 service estop_release"))
        response.success, response.message = True, "estop released: the robot stands until a fresh /cmd_vel"
        self.log.info("estop released (service estop_release): the robot stands until a fresh /cmd_vel")
        return response

    # -- the bus to ROS ------------------------------------------------------------------------

    def _on_servo(self, key: str, msg: m.ServoCommand) -> None:
        with self._lock:
            self._joints[msg.leg] = (msg.targets_seq, msg.joint_rad)
            self._quiet_ticks = 0
            if len(self._joints) == len(m.LEGS) and msg.targets_seq != self._published_seq \
                    and all(s == msg.targets_seq for s, _ in self._joints.values()):
                self._publish_joints(msg.targets_seq)

    def _publish_joints(self, seq) -> None:
        """/joint_states of the positions the legs hold now (under the lock)."""
        self._js.header.stamp = self.ros.get_clock().now().to_msg()
        self._js.position = [q for n in m.LEGS for q in self._joints[n][1]]
        self._pub_joints.publish(self._js)
        self._published_seq, self._ticks_since = seq, 0
        self.joint_states += 1

    def _on_targets(self, key: str, msg: m.FootTargets) -> None:
        with self._lock:
            self._ticks_since += 1
            self._quiet_ticks += 1
            if len(self._joints) == len(m.LEGS):
                one_set = len({s for s, _ in self._joints.values()}) == 1  # (not a set still coming in)
                if self._ticks_since >= STRAY_TICKS or one_set and min(self._quiet_ticks, self._ticks_since) >= HOLD_TICKS:
                    self._publish_joints(self._published_seq)  # the legs hold: their positions at the planner's rate
        o = self._odom
        o.header.stamp = self.ros.get_clock().now().to_msg()
        p, q = o.pose.pose.position, o.pose.pose.orientation
        p.x, p.y, p.z = (c * MM for c in msg.body_xyz)
        q.x, q.y, q.z, q.w = rpy_quaternions(msg.body_rpy).tolist()
        t = o.twist.twist
        t.linear.x, t.linear.y, t.angular.z = msg.velocity[0] * MM, msg.velocity[1] * MM, msg.velocity[2]
        self._pub_odom.publish(o)

    def _on_imu(self, key: str, msg) -> None:
        if msg.status != "ok":  # the numbers are the last good sample's: nothing new
            return
        u = self._imu
        u.header.stamp = self.ros.get_clock().now().to_msg()
        a, w = u.linear_acceleration, u.angular_velocity
        (a.x, a.y, a.z), (w.x, w.y, w.z) = msg.accel, msg.gyro
        self._pub_imu.publish(u)

    def _on_event(self, key: str, ev: m.Event) -> None:
        text = f"{ev.source}: {ev.message}"
        if ev.level == "error":
            self.log.error(text)
        elif ev.level == "warning":
            self.log.warning(text)
        else:
            self.log.info(text)

    # -- running -------------------------------------------------------------------------------

    def spin(self, until=None) -> None:
        """Serve ROS (/cmd_vel, the services, the parameters) in this thread until until() is true,
        Ctrl-C, or ROS shuts down (rclpy's own SIGINT and SIGTERM handling)."""
        from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

        ex = SingleThreadedExecutor(context=self.context)
        ex.add_node(self.ros)
        try:
            while self.context.ok() and not (until is not None and until()):
                ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            ex.remove_node(self.ros)
            ex.shutdown()

    def close(self) -> None:
        try:
            self.stop()
        finally:
            self.bus.close()
            self.ros.destroy_node()
            if self._owns_context and self.context.ok():
                self._rclpy.shutdown(context=self.context)
