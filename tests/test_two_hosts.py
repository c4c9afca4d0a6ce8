"""The robot and a laptop as two hosts: two network namespaces joined by a veth pair
(10.201.0.1 the robot, 10.201.0.2 the laptop, addresses used only inside the namespaces made
here), the nodes started inside them (`tests/hosts.py`, `quadarm record`, `quadarm router`), the
link cut by setting the laptop's end down. Everything made is removed afterwards, also on
failure.

This needs root (``ip netns``). Elsewhere these tests skip, saying why; under CI=true (CI runs
as root) they fail instead."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core import messages as m
from tests.test_bus import wait_until

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ROBOT_IP, LAPTOP_IP = "10.201.0.1", "10.201.0.2"
PLAIN = f"tcp/{ROBOT_IP}:7447"
SECURE = f"tls/{ROBOT_IP}:7448"
FL_UP = (100.0, 10.0, -55.0)  # fl lifted 15 mm (its base frame)
_runs = itertools.count()


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


class Proc:
    """A process in a namespace: stdin for commands, stdout lines ("ready", "done ..."), a log."""

    def __init__(self, ns: str, args: list[str], log: Path, stdin: bool = True):
        self.log = log
        self.f = open(log, "w")
        self.p = subprocess.Popen(["ip", "netns", "exec", ns, *args], cwd=ROOT, text=True, stderr=self.f,
                                  stdout=subprocess.PIPE, stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                  env=dict(os.environ, PYTHONUNBUFFERED="1", CI="true"))

    def expect(self, word: str, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            line = self.p.stdout.readline()
            if not line and self.p.poll() is not None:
                break
            if line.strip().startswith(word):
                return
        raise AssertionError(f"no {word!r} from {self.p.args}:\n{self.log.read_text()[-3000:]}")

    def send(self, line: str, wait: bool = False) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()
        if wait:
            self.expect("done")

    def stop(self) -> int | None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)  # ip netns exec passes it on (it execs)
        try:
            return self.p.wait(15)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(10)
            return None
        finally:
            self.f.close()


class TwoHosts:
    """Two namespaces, robot and laptop, with a veth pair between them."""

    def __init__(self, tmp: Path):
        run = f"{os.getpid() % 100000}{next(_runs)}"
        self.tmp = tmp
        self.robot, self.laptop = f"quadarm-{run}-robot", f"quadarm-{run}-laptop"
        self.veth = (f"qa{run}r", f"qa{run}l")  # names of at most 15 characters
        self.procs: list[Proc] = []
        self.made: list[str] = []

    def make(self) -> None:
        try:
            r = _ip("netns", "add", self.robot, check=False)
        except FileNotFoundError:
            r = None
        if r is None or r.returncode != 0:
            why = "no ip command" if r is None else r.stderr.strip()
            msg = (f"ip netns is refused here ({why}): the two-host tests need root (CAP_SYS_ADMIN and CAP_NET_ADMIN) to make network namespaces "
                   f"(uid {os.getuid()})")
            if os.environ.get("CI") == "true":
                pytest.fail(msg + "; CI runs as root and must run them")
            pytest.skip(msg)
        self.made.append(self.robot)
        _ip("netns", "add", self.laptop)
        self.made.append(self.laptop)
        _ip("link", "add", self.veth[0], "netns", self.robot, "type", "veth", "peer", "name", self.veth[1], "netns", self.laptop)
        for ns, dev, addr in ((self.robot, self.veth[0], ROBOT_IP), (self.laptop, self.veth[1], LAPTOP_IP)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")

    def cut(self) -> float:
        _ip("-n", self.laptop, "link", "set", self.veth[1], "down")
        return time.monotonic()

    def heal(self) -> float:
        _ip("-n", self.laptop, "link", "set", self.veth[1], "up")
        return time.monotonic()

    def start(self, ns: str, name: str, args: list[str], stdin: bool = True) -> Proc:
        p = Proc(ns, args, self.tmp / f"{name}.log", stdin)
        self.procs.append(p)
        return p

    def host(self, ns: str, role: str, *opts: str) -> tuple[Proc, "Seen"]:
        out = self.tmp / f"{role}.jsonl"
        p = self.start(ns, role, [str(BIN / "python"), "-m", "tests.hosts", role, str(out), *opts])
        p.expect("ready")
        return p, Seen(out)

    def close(self) -> dict:
        codes = {p.log.stem: p.stop() for p in reversed(self.procs)}
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)  # takes its end of the veth pair with it
        return codes


class Seen:
    """What a host's process saw on the bus (its JSON lines), read as they grow."""

    def __init__(self, path: Path):
        self.path, self.pos, self.rows = path, 0, []

    def all(self) -> list[tuple[float, str, dict]]:
        if self.path.exists():
            with open(self.path) as f:
                f.seek(self.pos)
                for line in f:
                    if not line.endswith("\n"):
                        break
                    self.pos += len(line)
                    d = json.loads(line)
                    self.rows.append((d["t"], d["k"], d["m"]))
        return self.rows

    def on(self, key: str, since: float = 0.0) -> list[tuple[float, dict]]:
        return [(t, msg) for t, k, msg in self.all() if k == key and t >= since]

    def events(self, kind: str, since: float = 0.0) -> list[tuple[float, dict]]:
        return [(t, e) for t, e in self.on(m.EVENTS.key, since) if e["kind"] == kind]


@pytest.fixture
def hosts(tmp_path):
    h = TwoHosts(tmp_path)
    try:
        h.make()
        yield h
    finally:
        h.close()


def feet_of(robot, seen: Seen, leg: str, since: float = 0.0) -> list[tuple[float, np.ndarray]]:
    """Where leg's servo commands put its foot (its base frame), by time."""
    k = robot.legs[leg]
    return [(t, k.forward(np.asarray(s["joint_rad"]))) for t, s in seen.on(m.LEG_SERVO.of(leg), since)]


def walking(seen: Seen, since: float) -> bool:
    return any(t["mode"] == "walk" and t["velocity"][0] > 0 for _, t in seen.on(m.GAIT_TARGETS.key, since)[-20:])


def test_planner_on_the_laptop_the_link_cut_and_back(hosts, robot):
    """The planner (and the commander, and a recorder) on the laptop. Cut the link with fl
    lifted: every leg says planner_lost within 500 ms, fl is on the ground within 1.5 s, no
    command leaves the envelope. The link back: nothing moves until a fresh command, then the
    robot walks; the recorder recorded across the gap."""
    _, rs = hosts.host(hosts.robot, "robot", "--listen", PLAIN)
    op, _ = hosts.host(hosts.laptop, "operator", "--connect", PLAIN, "--planner")
    rec_file = hosts.tmp / "laptop.mcap"
    rec = hosts.start(hosts.laptop, "record", [str(BIN / "quadarm"), "record", "--out", str(rec_file), "--mode", "client",
                                               "--connect", PLAIN], stdin=False)
    assert wait_until(lambda: "recording" in rec.log.read_text() or rec.p.poll() is not None, 60), "the recorder did not start"
    assert rec.p.poll() is None, rec.log.read_text()[-2000:]
    op.send("velocity 40")
    t0 = time.monotonic()
    assert wait_until(lambda: walking(rs, t0), 30), "the robot never walked with the planner on the laptop"
    op.send(f"leg fl {' '.join(map(str, FL_UP))}")
    ground = robot.stance_foot_mm[2]
    assert wait_until(lambda: any(np.abs(p - FL_UP).max() < 0.1 for _, p in feet_of(robot, rs, "fl", t0)), 30), \
        "fl never lifted"

    t_cut = hosts.cut()
    assert wait_until(lambda: {e["source"] for _, e in rs.events("planner_lost", t_cut)} >= {f"leg/{n}" for n in m.LEGS}, 5)
    lost = {e["source"]: t for t, e in rs.events("planner_lost", t_cut)}
    assert max(lost.values()) - t_cut <= 0.5, {k: round(v - t_cut, 3) for k, v in lost.items()}
    assert wait_until(lambda: any(abs(p[2] - ground) < 0.05 for _, p in feet_of(robot, rs, "fl", t_cut)), 3), \
        ([(round(t - t_cut, 3), round(p[2], 2)) for t, p in feet_of(robot, rs, "fl", t_cut - 0.3)],
         [(round(t - t_cut, 3), e["source"], e["message"]) for t, e in rs.on(m.EVENTS.key, t_cut - 0.3)])
    t_down = next(t for t, p in feet_of(robot, rs, "fl", t_cut) if abs(p[2] - ground) < 0.05)
    assert t_down - t_cut <= 1.5, f"fl on the ground {t_down - t_cut:.2f} s after the cut"
    op.send("quiet")  # and the operator lets go of the controls while the link is down
    time.sleep(1.5)
    for n in m.LEGS:  # every command the legs gave, before and after: inside the limits and the envelope
        k = robot.legs[n]
        for _, s in rs.on(m.LEG_SERVO.of(n)):
            q = np.asarray(s["joint_rad"])
            r = k.inverse(k.forward(q), current=q)
            assert r.ok and not r.clamped, (n, s)

    t_heal = hosts.heal()
    assert wait_until(lambda: rs.events("resynced", t_heal), 20), "the planner never started again from the legs"
    assert {e["source"] for _, e in rs.events("planner_back", t_heal)} == {f"leg/{n}" for n in m.LEGS}
    held = {n: feet_of(robot, rs, n, t_cut)[-1][1] for n in m.LEGS}
    time.sleep(2.0)
    for n in m.LEGS:  # nothing moved
        moved = [np.abs(p - held[n]).max() for _, p in feet_of(robot, rs, n, t_heal)]
        assert not moved or max(moved) < 0.1, (n, max(moved))
    assert all(t["mode"] == "halt" for _, t in rs.on(m.GAIT_TARGETS.key, time.monotonic() - 1.0))

    t_fresh = time.monotonic()
    op.send("velocity 40")  # a fresh command
    assert wait_until(lambda: walking(rs, t_fresh), 10), "the robot did not walk on a fresh command"
    assert wait_until(lambda: any(np.abs(p - held["fl"]).max() > 2.0 for _, p in feet_of(robot, rs, "fl", t_fresh)), 10)

    assert rec.stop() == 0, rec.log.read_text()[-2000:]
    from mcap.reader import make_reader

    with open(rec_file, "rb") as f:
        times = [msg.log_time for _, ch, msg in make_reader(f).iter_messages() if ch.topic == m.GAIT_TARGETS.key]
    assert times, "the recorder recorded nothing"
    gap = np.diff(np.array(times)) / 1e9
    assert gap.max() > (t_heal - t_cut) - 0.5, "the recording shows no gap where the link was down"
    wall_cut = time.time() - (time.monotonic() - t_cut)
    assert times[0] / 1e9 < wall_cut - 1.0 and times[-1] / 1e9 > wall_cut + (t_heal - t_cut) + 2.0, \
        "the recorder did not record both sides of the gap"


def test_commander_on_the_laptop_the_link_cut(hosts):
    """The planner on the robot, the commander on the laptop repeating at 10 Hz. Cut the link:
    the planner's velocity in use is 0 within 1.5 s, command_expired said once. What the link
    queued while it was down arrives all at once when it comes back: none of it moves the robot."""
    _, rs = hosts.host(hosts.robot, "robot", "--listen", PLAIN, "--planner")
    op, _ = hosts.host(hosts.laptop, "operator", "--connect", PLAIN, "--rate", "10")
    op.send("velocity 40")
    t0 = time.monotonic()
    assert wait_until(lambda: any(t["velocity"][0] >= 39.9 for _, t in rs.on(m.GAIT_TARGETS.key, t0)), 30)

    t_cut = hosts.cut()
    assert wait_until(lambda: any(t["velocity"] == [0.0, 0.0, 0.0] for _, t in rs.on(m.GAIT_TARGETS.key, t_cut)), 5)
    t_zero = next(t for t, x in rs.on(m.GAIT_TARGETS.key, t_cut) if x["velocity"] == [0.0, 0.0, 0.0])
    assert t_zero - t_cut <= 1.5, f"velocity 0 only {t_zero - t_cut:.2f} s after the cut"
    time.sleep(1.0)
    assert len(rs.events("command_expired", t_cut)) == 1
    op.send("quiet")

    t_heal = hosts.heal()
    time.sleep(3.0)  # the link is back and what it queued has arrived
    after = rs.on(m.GAIT_TARGETS.key, t_heal)
    assert after and all(t["velocity"] == [0.0, 0.0, 0.0] for _, t in after), "a late command moved the robot"
    assert len(rs.events("command_expired", t_cut)) == 1, "said once"
    t_fresh = time.monotonic()
    op.send("velocity 40")
    assert wait_until(lambda: walking(rs, t_fresh), 10), "a fresh command after the partition must be obeyed"


def test_the_locked_bus_across_the_two_hosts(hosts, tmp_path):
    """`secure init --endpoint tls/ROBOT:7448`: the router on the robot, the planner on the
    laptop, each node with its own identity. The robot walks; a node with no certificate is
    refused; the viewer may stop the robot but not release it; the planner may."""
    prof = tmp_path / "keys"
    r = subprocess.run([str(BIN / "quadarm"), "secure", "init", str(prof), "--endpoint", SECURE], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    router = hosts.start(hosts.robot, "router", [str(BIN / "quadarm"), "router", "--secure", str(prof)], stdin=False)
    assert wait_until(lambda: "router listening" in router.log.read_text() or router.p.poll() is not None, 60)
    assert router.p.poll() is None, router.log.read_text()[-2000:]
    _, rs = hosts.host(hosts.robot, "robot", "--secure", str(prof))
    op, _ = hosts.host(hosts.laptop, "operator", "--secure", str(prof), "--planner")
    op.send("velocity 40")
    t0 = time.monotonic()
    assert wait_until(lambda: walking(rs, t0) and all(rs.on(m.LEG_SERVO.of(n), t0) for n in m.LEGS), 30), \
        router.log.read_text()[-2000:]
    tseqs = {t["seq"] for _, t in rs.on(m.GAIT_TARGETS.key, t0)}
    assert all(s["targets_seq"] in tseqs for n in m.LEGS for _, s in rs.on(m.LEG_SERVO.of(n), t0)[-10:])

    intruder = subprocess.run(["ip", "netns", "exec", hosts.laptop, str(BIN / "python"), "-c", _NO_CERT, SECURE,
                               str(prof / "ca.pem")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert intruder.stdout.strip() == "refused", (intruder.stdout, intruder.stderr[-1000:])

    def statuses(since):
        return {n: {s["status"] for _, s in rs.on(m.LEG_STATE.of(n), since)} for n in m.LEGS}

    t1 = time.monotonic()
    op.send("estop viewer", wait=True)
    assert wait_until(lambda: all("estop" in v for v in statuses(t1).values()), 10), statuses(t1)
    t2 = time.monotonic()
    op.send("release viewer", wait=True)
    time.sleep(1.0)
    assert not rs.on(m.ESTOP_RELEASE.key, t2), "the router let the viewer's release through"
    assert all(v == {"estop"} for v in statuses(t2 + 0.2).values()), statuses(t2 + 0.2)
    t3 = time.monotonic()
    op.send("release planner", wait=True)
    assert wait_until(lambda: all("ok" in v for v in statuses(t3).values()), 10), statuses(t3)


_NO_CERT = """
import json, sys, zenoh
c = zenoh.Config()
for k, v in {"mode": "client", "connect/endpoints": [sys.argv[1]], "listen/endpoints": [],
             "scouting/multicast/enabled": False, "transport/link/tls": {"root_ca_certificate": sys.argv[2]}}.items():
    c.insert_json5(k, json.dumps(v))
try:
    zenoh.open(c).close()
    print("connected")
except zenoh.ZError:
    print("refused")
"""
