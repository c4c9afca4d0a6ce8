"""The tick's path across processes: how its messages are sent (the urgent topics' priority), the
real-time scheduler of `quadarm node/router --realtime`, and the legs of one process sending
their servo commands before their states. Behaviour only: no timing is asserted."""

from __future__ import annotations

import os
import subprocess
import threading

import pytest
import zenoh

from core import messages as m
from core.bus import BusOptions, Node, open_session
from leg.node import LegNodes
from tests.test_bus import QUADARM, Procs, procs, wait_until  # noqa: F401 (procs: a fixture)

SCHED_FIFO = 1  # /proc/PID/task/TID/stat's policy field


def _samples(endpoint: str, send) -> dict[str, zenoh.Sample]:
    """send(node) in one session; the last sample of each key as another session, linked to it
    over tcp, receives it."""
    got: dict[str, zenoh.Sample] = {}
    lock = threading.Lock()

    def on_sample(sample):
        with lock:
            got[str(sample.key_expr)] = sample

    with open_session(BusOptions(listen=[endpoint])) as a, open_session(BusOptions(connect=[endpoint])) as b:
        sub = b.declare_subscriber("quadarm/**", on_sample)
        node = Node(a, "probe")
        try:
            def sent():
                send(node)
                with lock:
                    return len(got) >= 4
            assert wait_until(sent, 10, interval=0.1), f"received only {sorted(got)}"
        finally:
            node.close()
            sub.undeclare()
    return got


def test_the_tick_path_and_the_estop_are_sent_at_real_time_priority_the_rest_at_zenohs_default(endpoint, make_targets):
    servo = m.ServoCommand(leg="fl", joint_rad=(0.0, 0.0, 0.0), servo_deg=(90.0, 90.0, 90.0), pulse_us=(1500.0, 1500.0, 1500.0),
                           targets_seq=0, targets_stamp_ns=1)

    def send(node):
        node.publish(m.GAIT_TARGETS.key, make_targets({n: (0.0, 60.0, -70.0) for n in m.LEGS}))
        node.publish(m.LEG_SERVO.of("fl"), servo)
        node.publish(m.ESTOP_ENGAGE.key, m.Estop(source="test", reason="probe"))
        node.publish_event("probe", "a probe")

    got = _samples(endpoint, send)
    for key in (m.GAIT_TARGETS.key, m.LEG_SERVO.of("fl"), m.ESTOP_ENGAGE.key):
        assert got[key].priority == zenoh.Priority.REAL_TIME, key
    assert got[m.EVENTS.key].priority == zenoh.Priority.DATA
    assert {t.key for t in m.TOPICS if t.urgent} == {m.GAIT_TARGETS.key, m.LEG_SERVO.key, m.ESTOP_ENGAGE.key}


def test_the_legs_of_one_process_send_every_servo_command_of_a_tick_before_any_state(robot, endpoint, make_targets):
    # in one session a direct subscriber is called inside the put: the calls' order is the puts'
    order: list[str] = []
    with open_session(BusOptions(listen=[endpoint])) as s:
        subs = [s.declare_subscriber(k, zenoh.handlers.Callback(lambda sample: order.append(str(sample.key_expr)), indirect=False))
                for k in (m.LEG_SERVO.wildcard, m.LEG_STATE.wildcard)]
        legs = LegNodes(s, robot)
        planner = Node(s, "planner")
        try:
            stance = tuple(float(v) for v in robot.stance_foot_mm)
            planner.publish(m.GAIT_TARGETS.key, make_targets({n: stance for n in m.LEGS}, seq=0, stamp_ns=m.now_ns()))
            assert wait_until(lambda: len(order) >= 8, 5), order
        finally:
            planner.close()
            legs.close()
            for sub in subs:
                sub.undeclare()
    servo = [i for i, k in enumerate(order) if k.endswith("/servo")]
    state = [i for i, k in enumerate(order) if k.endswith("/state")]
    assert len(servo) == 4 and len(state) == 4, order  # a first tick: every leg says its state
    assert max(servo) < min(state), order


def _can_realtime() -> bool:
    try:
        r = subprocess.run(["chrt", "--fifo", "1", "true"], capture_output=True)
    except OSError:
        return False
    return r.returncode == 0


def _policies(pid: int) -> dict[str, int]:
    """Each thread of a process (name#tid) -> its scheduling policy."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = open(f"/proc/{pid}/task/{tid}/stat").read()
            name = open(f"/proc/{pid}/task/{tid}/comm").read().strip()
        except OSError:
            continue
        out[f"{name}#{tid}"] = int(stat[stat.rindex(")") + 2:].split()[38])  # field 41: policy
    return out


@pytest.mark.skipif(not _can_realtime(), reason="this machine does not let us use the real-time scheduler")
def test_realtime_puts_the_router_and_a_node_with_every_thread_zenoh_starts_on_the_real_time_scheduler(endpoint, procs):
    procs.start("router", "router", "--listen", endpoint, "--realtime")
    assert procs.wait_log("router", "router listening", 20), procs.log("router")
    procs.start("bridge", "node", "bridge", "fl", "--connect", endpoint, "--realtime")
    assert procs.wait_log("bridge", "node bridge/fl running", 20), procs.log("bridge")
    for name in ("router", "bridge"):
        policies = _policies(procs.procs[name].pid)
        assert len(policies) > 3 and all(p == SCHED_FIFO for p in policies.values()), (name, policies)
    procs.start("plain", "node", "bridge", "fr", "--connect", endpoint)  # without it: the normal scheduler
    assert procs.wait_log("plain", "node bridge/fr running", 20), procs.log("plain")
    assert SCHED_FIFO not in _policies(procs.procs["plain"].pid).values()


def test_realtime_refused_says_what_would_allow_it_and_starts_nothing(endpoint, tmp_path):
    # a process without CAP_SYS_NICE and no rtprio limit (a plain user's, here made from ours)
    cmd = [str(QUADARM), "node", "gait", "--listen", endpoint, "--realtime", "--duration", "1"]
    if os.geteuid() == 0:
        cmd = ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", *cmd]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=tmp_path, env=dict(os.environ, CI="true"))
    if r.returncode == 0:
        pytest.skip(f"this process may use the real-time scheduler here: {r.stderr.strip()[-200:]}")
    assert r.returncode == 2, r.stderr
    assert "--realtime" in r.stderr and "CAP_SYS_NICE" in r.stderr and "ulimit -r" in r.stderr, r.stderr
    assert "ticks" not in r.stderr  # the planner never ran
