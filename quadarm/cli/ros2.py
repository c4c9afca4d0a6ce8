"""`quadarm ros2`: the robot on ROS 2 (joint states, odometry, the robot description, /cmd_vel, the
estop as services; quadarm/ros2.py). It needs the extra quadarm[ros2]; without it the command
says how to install it, and nothing else of the CLI needs it."""

from __future__ import annotations

import argparse
import sys
import time

from core import messages as msgs
from core import secure
from core.bus import add_bus_arguments, open_session

from .common import EXIT_FAIL, EXIT_OK, InputError, bus_options, finite, robot_of


def cmd_ros2(args) -> int:
    finite(**{"--duration": args.duration})
    if args.duration is not None and args.duration <= 0:
        raise InputError("--duration must be positive (seconds)")
    from quadarm import ros2
    from quadarm.launch import terminate_as_interrupt
    from sim.urdf import to_urdf

    try:
        ros2.import_rclpy()  # first: it may start this command again with the ROS libraries' path
    except ros2.RosUnavailable as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    robot = robot_of(args)
    opts = bus_options(args)
    release = None
    if opts.secure:
        opts.identity = opts.identity or secure.identity_of(opts.namespace, ros2.BUS_NAME)
        if not secure.may_publish(opts.secure, opts.identity, msgs.ESTOP_RELEASE):
            release = (f"identity {opts.identity} may not release the estop on this locked bus (only those with teleop's "
                       f"rights may: run quadarm ros2 as {secure.identity_of(opts.namespace, ros2.BUS_NAME)})")
    session = open_session(opts)
    node = None
    try:
        with terminate_as_interrupt():
            node = ros2.RosNode(session, to_urdf(robot), args.gait, release, args.ros_args)
            print(f"quadarm: ros2: node {node.ros.get_fully_qualified_name()} (ROS_DOMAIN_ID "
                  f"{node.context.get_domain_id()}): joint_states, odom, robot_description out; cmd_vel, estop, "
                  f"estop_release in; gait {node.gait}", file=sys.stderr, flush=True)
            end = None if args.duration is None else time.monotonic() + args.duration
            node.spin(None if end is None else (lambda: time.monotonic() >= end))
    except ValueError as e:
        raise InputError(str(e)) from None
    except ros2.RosUnavailable as e:
        print(f"quadarm: error: {e}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.close()
            print(f"quadarm: ros2: {node.joint_states} joint states out, {node.commands} velocity commands in",
                  file=sys.stderr, flush=True)
        session.close()
    return EXIT_OK


def add_commands(sub, common) -> None:
    r2 = sub.add_parser("ros2", parents=[common], help="the robot on ROS 2: /joint_states, /odom, /robot_description out, "
                        "/cmd_vel and estop services in (needs quadarm[ros2]: scripts/setup --ros2)")
    r2.add_argument("--gait", choices=msgs.GAITS, default="trot", help="the gait /cmd_vel walks in (default trot; "
                    "the ROS parameter gait changes it)")
    r2.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    r2.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None, metavar="ARG",
                    help="the rest goes to ROS, as for any ROS node (e.g. --ros-args -p gait:=crawl --log-level debug)")
    add_bus_arguments(r2)
    r2.set_defaults(func=cmd_ros2)
