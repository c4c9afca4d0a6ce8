"""The locked bus (core/secure.py): mutual TLS, a password per node, the router's access list.

The profile (CA, keys, certificates, passwords) is made in the test with `quadarm secure init`
into a temporary directory. One secure robot for the module: `quadarm router --secure` and nine
`quadarm node ...` processes (planner, four legs, four bridges) with their own identities; test
sessions connect with identities of the profile (recorder, viewer, teleop, leg-fl) or as
intruders. Every process is terminated and waited for, every session closed; fresh ports."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from core import messages as m
from core import secure
from core.bus import BusOptions, Node, Repeater, open_session
from tests.conftest import _free_port as free_port  # ephemeral: never 7447/7448
from tests.test_bus import wait_until

# make test (pytest-xdist): these tests share one secure robot (ten processes), so one worker runs them all
pytestmark = pytest.mark.xdist_group("secure")

QUADARM = Path(sys.executable).parent / "quadarm"
TARGETS = m.GAIT_TARGETS.key
EVIL_SEQ = 900_000_000  # the intruders' messages carry this seq: never the planner's


def quadarm(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([str(QUADARM), *args], capture_output=True, text=True, timeout=60, env=dict(os.environ, CI="true"))
    if check:
        assert r.returncode == 0, r.stderr
    return r


class Procs:
    def __init__(self, logdir: Path):
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.logdir / f"{name}.log", "wb") as f:
            p = subprocess.Popen([str(QUADARM), *args], stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=dict(os.environ, PYTHONUNBUFFERED="1", CI="true"), cwd=self.logdir)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def wait_log(self, name: str, text: str, timeout: float) -> bool:
        return bool(wait_until(lambda: text in self.log(name) or self.procs[name].poll() is not None, timeout)) and text in self.log(name)

    def stop(self) -> dict[str, int | None]:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes: dict[str, int | None] = {}
        end = time.monotonic() + 8.0
        for n, p in self.procs.items():
            try:
                codes[n] = p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                codes[n] = None
                p.kill()
                p.wait(10)
        return codes


class Sessions:
    def __init__(self):
        self.opened: list[zenoh.Session] = []

    def open(self, cfg_or_opts, retry_s: float = 0.0) -> zenoh.Session:
        end = time.monotonic() + retry_s
        while True:
            try:
                s = zenoh.open(cfg_or_opts) if isinstance(cfg_or_opts, zenoh.Config) else open_session(cfg_or_opts)
                break
            except zenoh.ZError:
                if time.monotonic() >= end:
                    raise
                time.sleep(0.2)
        self.opened.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.opened):
            try:
                s.close()
            except Exception:
                pass
        self.opened.clear()


class Rec:
    """Keeps every sample: (arrival time, key, payload)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.all: list[tuple[float, str, bytes]] = []

    def __call__(self, sample) -> None:
        with self.lock:
            self.all.append((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    def msgs(self, key: str, since: float = 0.0) -> list:
        with self.lock:
            recs = [r for r in self.all if r[1] == key and r[0] >= since]
        out = []
        for _, k, data in recs:
            try:
                out.append(m.decode(data, m.topic_for_key(k).type))
            except m.DecodeError:
                pass
        return out

    def keys(self, since: float = 0.0) -> set[str]:
        with self.lock:
            return {r[1] for r in self.all if r[0] >= since}


def ident(profile: Path, name: str, **kw) -> BusOptions:
    return BusOptions(mode="client", secure=str(profile), identity=name, **kw)


def watch(sessions: Sessions, opts, key: str = "quadarm/**", retry_s: float = 10.0):
    s = sessions.open(opts, retry_s)
    rec = Rec()
    s.declare_subscriber(key, rec)
    return s, rec


def raw_client(endpoint: str, ca: Path, cert: Path | None, key: Path | None, user: str, password: str) -> zenoh.Config:
    """A client config by hand: what an intruder could put together."""
    c = zenoh.Config()
    tls = {"root_ca_certificate": str(ca), "enable_mtls": cert is not None}
    if cert is not None:
        tls.update(connect_certificate=str(cert), connect_private_key=str(key))
    for k, v in {"mode": "client", "connect/endpoints": [endpoint], "listen/endpoints": [],
                 "scouting/multicast/enabled": False, "scouting/gossip/enabled": False,
                 "transport/link/tls": tls, "transport/auth/usrpwd": {"user": user, "password": password}}.items():
        c.insert_json5(k, json.dumps(v))
    return c


def far_targets(seq: int = EVIL_SEQ) -> m.FootTargets:
    """A valid targets message with every foot 2 m away: a leg that took it would say unreachable."""
    far = (2000.0, 0.0, -2000.0)
    return m.FootTargets(seq=seq, stamp_ns=m.now_ns(), gait="trot", mode="stand", feet=m.PerLeg3(far, far, far, far),
                         contact=m.PerLegBool(True, True, True, True), phase=0.0, leg_phase=m.PerLegFloat(0, 0, 0, 0),
                         margin_mm=20.0, com_xy=(0.0, 0.0), body_xyz=(0.0, 0.0, 70.0), body_rpy=(0.0, 0.0, 0.0),
                         velocity=(0.0, 0.0, 0.0))


def evil_servo(leg: str) -> m.ServoCommand:
    return m.ServoCommand(seq=EVIL_SEQ, stamp_ns=m.now_ns(), leg=leg, joint_rad=(0.0, 1.5, 1.5), servo_deg=(90.0, 170.0, 170.0),
                          pulse_us=(1500.0, 2400.0, 2400.0), targets_seq=EVIL_SEQ, targets_stamp_ns=m.now_ns())


def intruded(rec: Rec, since: float) -> dict[str, list]:
    """What of the intruders' traffic the observer saw, and its effect on the legs."""
    out = {
        "targets": [t for t in rec.msgs(TARGETS, since) if t.seq >= EVIL_SEQ],
        "servo": [s for n in m.LEGS for s in rec.msgs(m.LEG_SERVO.of(n), since) if s.seq >= EVIL_SEQ or s.targets_seq >= EVIL_SEQ],
        "unreachable": [s for n in m.LEGS for s in rec.msgs(m.LEG_STATE.of(n), since) if s.status not in ("ok", "clamped")],
        "velocity": [v for v in rec.msgs(m.CMD_VELOCITY.key, since) if v.seq >= EVIL_SEQ],
    }
    return {k: v for k, v in out.items() if v}


class Relay:
    """A TCP relay on loopback that records every byte it forwards, both ways."""

    def __init__(self, target_port: int):
        self.target = target_port
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self.data = bytearray()
        self.lock = threading.Lock()
        self.socks: list[socket.socket] = []
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def _accept(self) -> None:
        while True:
            try:
                a, _ = self.srv.accept()
            except OSError:
                return
            b = socket.create_connection(("127.0.0.1", self.target))
            self.socks += [a, b]
            for src, dst in ((a, b), (b, a)):
                t = threading.Thread(target=self._pump, args=(src, dst), daemon=True)
                t.start()
                self.threads.append(t)

    def _pump(self, src, dst) -> None:
        try:
            while chunk := src.recv(65536):
                with self.lock:
                    self.data += chunk
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def bytes(self) -> bytes:
        with self.lock:
            return bytes(self.data)

    def close(self) -> None:
        for s in (self.srv, *self.socks):  # shutdown wakes the threads blocked in accept/recv
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        for t in self.threads:
            t.join(5)


# --- the profile ---------------------------------------------------------------------------------


def test_init_writes_a_complete_profile_derived_from_the_topics(tmp_path):
    d = tmp_path / "prof"
    r = quadarm("secure", "init", str(d), "--endpoint", f"tls/127.0.0.1:{free_port()}")
    prof = secure.Profile.load(d)
    assert set(prof.identities) == set(secure.IDENTITIES)
    from cryptography import x509

    ca = x509.load_pem_x509_certificate(prof.ca.read_bytes())
    for i in (*prof.identities, "router"):
        c = x509.load_pem_x509_certificate(prof.cert(i).read_bytes())
        assert c.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == i
        assert c.issuer == ca.subject
        assert stat.S_IMODE(prof.key(i).stat().st_mode) == 0o600
    san = x509.load_pem_x509_certificate(prof.cert("router").read_bytes()).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert stat.S_IMODE(prof.credentials.stat().st_mode) == 0o600
    users = [line.split(":")[0] for line in prof.credentials.read_text().splitlines()]
    assert users == list(prof.identities)
    assert len({prof.password(i) for i in prof.identities}) == len(prof.identities)
    assert quadarm("secure", "init", str(d), check=False).returncode == 2  # no silent overwrite

    g = secure.grants()
    assert {i for i, keys in g.publish.items() if "quadarm/cmd/velocity" in keys} == {"planner", "teleop", "ros2"}
    assert {i for i, keys in g.publish.items() if TARGETS in keys} == {"planner"}
    for n in m.LEGS:
        assert {i for i, keys in g.publish.items() if any(k.startswith(f"quadarm/leg/{n}/") for k in keys)} == {f"leg-{n}"}
        assert {i for i, keys in g.publish.items() if any(k.startswith(f"quadarm/bridge/{n}/") for k in keys)} == {f"bridge-{n}"}
    for i in secure.IDENTITIES:
        assert m.ESTOP_ENGAGE.key in g.publish[i]  # a stop must always get through
        assert (m.ESTOP_RELEASE.key in g.publish[i]) == (i in ("planner", "teleop", "ros2"))  # only those who command let it go
        assert (m.EVENTS.key in g.publish[i]) == (i not in ("recorder", "viewer"))
    for i in ("recorder", "viewer"):  # they read everything and publish nothing but an estop engage
        assert set(g.publish[i]) == {m.ESTOP_ENGAGE.key} and g.subscribe[i] == ["quadarm/**"]
    cfg = json.loads("\n".join(ln for ln in (d / "router.json5").read_text().splitlines() if not ln.startswith("//")))
    assert cfg["access_control"]["enabled"] is True and cfg["access_control"]["default_permission"] == "deny"
    assert cfg["listen"]["endpoints"][0].startswith("tls/")

    # a topic nobody owns cannot be forgotten: the generator refuses it
    orphan = m.Topic("quadarm/new/thing", m.Event, "a new topic")
    with pytest.raises(secure.SecureError, match="quadarm/new/thing has no publisher"):
        secure.grants((*m.TOPICS, orphan))


def test_the_router_certificate_is_valid_for_the_endpoint_and_the_names_given(tmp_path):
    """A profile for a LAN: the router's certificate names the endpoint's host (what the nodes
    dial) and every --san, besides localhost; `secure show` says so; an endpoint it does not
    cover is refused before TLS would refuse it with a misleading error."""
    from cryptography import x509

    d = tmp_path / "lan"
    quadarm("secure", "init", str(d), "--endpoint", "tls/10.201.0.1:7448", "--san", "robot.local", "--san", "fd00::7")
    prof = secure.Profile.load(d)
    san = x509.load_pem_x509_certificate(prof.cert("router").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["10.201.0.1", "fd00::7", "127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["robot.local", "localhost"]
    shown = quadarm("secure", "show", str(d)).stdout
    assert "valid for: IP:10.201.0.1, DNS:robot.local, IP:fd00::7, DNS:localhost, IP:127.0.0.1" in shown, shown
    assert "viewer: certificate CN viewer" in shown and f"may publish: {m.ESTOP_ENGAGE.key}" in shown
    assert "WARNING" not in shown

    for endpoint in ("tls/10.201.0.9:7448", "tls/other.local:7448"):
        with pytest.raises(secure.SecureError, match="not for"):
            secure.client_config(ident(d, "viewer", connect=[endpoint]), announce=False)
        r = quadarm("secure", "router-config", str(d), "--endpoint", endpoint, check=False)
        assert r.returncode == 2 and "valid for" in r.stderr, r.stderr
    secure.client_config(ident(d, "viewer", connect=["tls/robot.local:7448"]), announce=False)  # covered: no error
    for bad, says in ((["--endpoint", "tls/0.0.0.0:7448"], "the address the nodes dial"),
                      (["--san", "not a name"], "neither an IP address nor a DNS name")):
        r = quadarm("secure", "init", str(tmp_path / "bad"), *bad, check=False)
        assert r.returncode == 2 and says in r.stderr, r.stderr


def test_secure_refuses_peer_mode_listen_and_walk(tmp_path):
    d = tmp_path / "prof"
    quadarm("secure", "init", str(d))
    for args, says in ((["node", "leg", "fl", "--mode", "peer"], "--mode peer is refused"),
                       (["node", "gait", "--mode", "router"], "--mode router is refused"),
                       (["router", "--listen", "tcp/127.0.0.1:1"], "TLS only"),
                       (["node", "leg", "fl", "--listen", "tls/127.0.0.1:1"], "--listen is refused"),
                       (["node", "leg", "fl", "--connect", "tcp/127.0.0.1:1"], "TLS only"),
                       (["estop"], "--identity"),
                       (["estop", "--identity", "nobody"], "no identity 'nobody'"),
                       (["walk", "--duration", "1"], "walk --secure is refused")):
        r = quadarm(*args, "--secure", str(d), check=False)
        assert r.returncode == 2, (args, r.stderr)
        assert says in r.stderr, (args, r.stderr)


def _intrude(prof: Path, sessions: Sessions) -> None:
    """leg-fl publishes far-away targets and spoofs leg fr's servo; the recorder commands the
    planner, the targets and a servo; all with valid payloads, several times."""
    legfl = sessions.open(ident(prof, "leg-fl"), 5)
    recorder = sessions.open(ident(prof, "recorder"), 5)
    pub = legfl.declare_publisher(TARGETS)
    for i in range(10):
        pub.put(m.encode(far_targets(EVIL_SEQ + i)))
        legfl.put(TARGETS, m.encode(far_targets(EVIL_SEQ + 100 + i)))
        legfl.put(m.LEG_SERVO.of("fr"), m.encode(evil_servo("fr")))
        recorder.put(m.CMD_VELOCITY.key, m.encode(m.VelocityCommand(seq=EVIL_SEQ + i, vx=0.0, gait="stand")))
        recorder.put(TARGETS, m.encode(far_targets(EVIL_SEQ + 200 + i)))
        recorder.put(m.LEG_SERVO.of("rl"), m.encode(evil_servo("rl")))
        time.sleep(0.05)


def test_without_the_access_list_the_intruders_get_through(tmp_path):
    """The check of test_authenticated_nodes_cannot_publish_what_they_do_not_own can fail: the
    same profile with access_control off lets every one of the intruders' messages through, and a
    leg node takes the far-away targets. (Before the secure robot's tests: their robot, ten
    processes, runs from the first of them to the end of the module.)"""
    prof = tmp_path / "open"
    quadarm("secure", "init", str(prof), "--endpoint", f"tls/127.0.0.1:{free_port()}")
    quadarm("secure", "router-config", str(prof), "--no-access-control")
    procs, sessions = Procs(tmp_path), Sessions()
    try:
        procs.start("router", "router", "--secure", str(prof))
        assert procs.wait_log("router", "access list OFF", 20), procs.log("router")
        procs.start("leg-fr", "node", "leg", "fr", "--secure", str(prof))
        _, rec = watch(sessions, ident(prof, "viewer"))
        assert procs.wait_log("leg-fr", "node leg/fr running", 20), procs.log("leg-fr")
        time.sleep(0.5)
        t0 = time.monotonic()
        _intrude(prof, sessions)
        assert wait_until(lambda: {"targets", "servo", "velocity", "unreachable"} <= set(intruded(rec, t0)), 5), intruded(rec, t0)
        assert any(s.status == "unreachable" for s in rec.msgs(m.LEG_STATE.of("fr"), t0))
    finally:
        sessions.close()
        codes = procs.stop()
    assert all(rc is not None for rc in codes.values()), codes


# --- the secure robot ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def secure_robot(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure")
    port = free_port()
    quadarm("secure", "init", str(d / "prof"), "--endpoint", f"tls/127.0.0.1:{port}")
    prof = d / "prof"
    procs = Procs(d)
    sessions = Sessions()
    repeat = None
    try:
        procs.start("router", "router", "--secure", str(prof))
        assert procs.wait_log("router", "router listening", 20), procs.log("router")
        for n in m.LEGS:
            procs.start(f"leg-{n}", "node", "leg", n, "--secure", str(prof))
            procs.start(f"bridge-{n}", "node", "bridge", n, "--secure", str(prof), "--identity", f"bridge-{n}")
        procs.start("planner", "node", "gait", "--secure", str(prof), "--identity", "planner")
        s, rec = watch(sessions, ident(prof, "viewer"))
        teleop = sessions.open(ident(prof, "teleop"), 5)
        commander = Node(teleop, "teleop")
        repeat = Repeater(commander)  # the whole module long, as a commander does (a command lapses)
        repeat.set(m.CMD_VELOCITY.key, m.VelocityCommand(vx=40.0, gait="trot"))
        wait_until(lambda: any(t.mode == "walk" and t.velocity[0] > 0 for t in rec.msgs(TARGETS)[-20:]), 40)
        yield {"prof": prof, "port": port, "procs": procs, "sessions": sessions, "rec": rec, "teleop": teleop}
    finally:
        if repeat is not None:
            repeat.close()
            commander.close()
        sessions.close()
        codes = procs.stop()
        assert all(rc is not None for rc in codes.values()), codes


def test_positive_control_the_secure_robot_walks(secure_robot):
    procs, prof = secure_robot["procs"], secure_robot["prof"]
    for n in m.LEGS:
        assert procs.wait_log(f"leg-{n}", f"identity leg-{n}", 5), procs.log(f"leg-{n}")
        assert f"may publish: quadarm/leg/{n}/servo, quadarm/leg/{n}/state, quadarm/events, quadarm/estop/engage" in procs.log(f"leg-{n}")
    assert "identity planner" in procs.log("planner") and "quadarm/gait/targets" in procs.log("planner")
    _, rec = watch(secure_robot["sessions"], ident(prof, "recorder"))
    t0 = time.monotonic()
    assert wait_until(lambda: all(len(rec.msgs(m.LEG_SERVO.of(n), t0)) >= 20 for n in m.LEGS), 15), \
        ({k: len(rec.msgs(k, t0)) for k in rec.keys(t0)}, procs.log("planner")[-800:])
    # (the fixture returns once the planner walks: it may still be ramping up to 40 mm/s)
    assert wait_until(lambda: any(t.mode == "walk" and t.velocity[0] > 30 for t in rec.msgs(TARGETS, t0)), 10), \
        "the planner never walked"
    # the servo commands are read before the targets they answer (the robot walks on while this
    # reads), and those answering targets from before the recorder's first are not compared
    servos = {n: rec.msgs(m.LEG_SERVO.of(n), t0) for n in m.LEGS}
    targets = rec.msgs(TARGETS, t0)
    tseqs = {t.seq for t in targets}
    for n in m.LEGS:
        assert all(s.leg == n for s in servos[n])
        servo = [s for s in servos[n] if s.targets_seq >= min(tseqs)]
        assert sum(s.targets_seq in tseqs for s in servo) >= len(servo) - 3  # they answer the planner's targets
        assert {s.status for s in rec.msgs(m.LEG_STATE.of(n), t0)} == {"ok"}
        assert wait_until(lambda: rec.msgs(m.BRIDGE_TELEMETRY.of(n), t0), 5), f"no telemetry from bridge {n}"


@pytest.mark.parametrize("who", ["no certificate", "another CA", "wrong password", "cert of one, password of another"])
def test_intruders_are_refused_at_connect(secure_robot, tmp_path, who):
    prof = secure.Profile.load(secure_robot["prof"])
    ep = prof.endpoint
    pw = prof.password("recorder")
    if who == "no certificate":
        cfg = raw_client(ep, prof.ca, None, None, "recorder", pw)
    elif who == "another CA":
        quadarm("secure", "init", str(tmp_path / "other"))
        other = secure.Profile.load(tmp_path / "other")
        cfg = raw_client(ep, prof.ca, other.cert("recorder"), other.key("recorder"), "recorder", other.password("recorder"))
    elif who == "wrong password":
        cfg = raw_client(ep, prof.ca, prof.cert("recorder"), prof.key("recorder"), "recorder", pw + "x")
    else:  # the recorder's certificate with the planner's user and password: no subject matches
        cfg = raw_client(ep, prof.ca, prof.cert("recorder"), prof.key("recorder"), "planner", prof.password("planner"))
    got = []
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError as e:
        assert "Unable to connect" in str(e)
        assert who != "cert of one, password of another", "expected this one to connect and be given nothing"
        return
    try:
        s.put(m.CMD_VELOCITY.key, m.encode(m.VelocityCommand(seq=EVIL_SEQ, vx=0.0, gait="stand")))
        # (declared after the put: a session delivers its own puts to its own subscribers)
        s.declare_subscriber("quadarm/**", lambda sample: got.append(str(sample.key_expr)))
        time.sleep(1.5)  # the robot publishes ~1,000 messages a second meanwhile
    finally:
        s.close()
    assert who == "cert of one, password of another", f"{who}: zenoh.open should have refused"
    assert got == [], got[:5]
    assert not intruded(secure_robot["rec"], 0.0)


def test_authenticated_nodes_cannot_publish_what_they_do_not_own(secure_robot):
    prof, sessions = secure_robot["prof"], secure_robot["sessions"]
    _, rec = watch(sessions, ident(prof, "viewer"))
    time.sleep(0.5)
    t0 = time.monotonic()
    _intrude(prof, sessions)
    time.sleep(1.0)
    assert not intruded(rec, t0), intruded(rec, t0)
    # the robot's motion is unchanged: the legs answer the planner, who still walks at 40 mm/s
    # (the servo commands are taken before the targets: the robot walks on while this reads)
    servos = {n: rec.msgs(m.LEG_SERVO.of(n), t0) for n in m.LEGS}
    targets = rec.msgs(TARGETS, t0)
    assert len(targets) > 50 and all(t.mode == "walk" and t.velocity[0] > 30 for t in targets[-20:])
    tseqs = {t.seq for t in targets}
    for n in m.LEGS:
        servo = servos[n]
        assert len(servo) > 50 and all(s.targets_seq <= max(tseqs) + 2 for s in servo)
        # they answer the planner's targets (the watching session may miss a few of those)
        assert sum(s.targets_seq in tseqs for s in servo) >= len(servo) - 5, (n, sorted({s.targets_seq for s in servo} - tseqs)[:10])
        assert {s.status for s in rec.msgs(m.LEG_STATE.of(n), t0)} == {"ok"}
        assert all(t.acked_seq < EVIL_SEQ for t in rec.msgs(m.BRIDGE_TELEMETRY.of(n), t0))
    # what they may do still works: leg-fl may publish events; the recorder may not
    ev0 = time.monotonic()
    s = sessions.open(ident(prof, "leg-fl"))
    s.put(m.EVENTS.key, m.encode(m.Event(source="leg/fl", kind="note", message="allowed")))
    assert wait_until(lambda: any(e.kind == "note" for e in rec.msgs(m.EVENTS.key, ev0)), 3)
    r = sessions.open(ident(prof, "recorder"))
    r.put(m.EVENTS.key, m.encode(m.Event(source="recorder", kind="denied", message="not allowed")))
    time.sleep(0.5)
    assert not any(e.kind == "denied" for e in rec.msgs(m.EVENTS.key, ev0))


# --- encryption ----------------------------------------------------------------------------------


def test_traffic_is_encrypted_on_the_secure_profile_and_clear_on_plain_tcp(secure_robot, tmp_path):
    secret_words = (TARGETS.encode(), b"margin_mm", b"leg_phase")
    sessions = secure_robot["sessions"]
    relay = Relay(secure_robot["port"])
    try:
        _, rec = watch(sessions, ident(secure_robot["prof"], "viewer", connect=[f"tls/127.0.0.1:{relay.port}"]), TARGETS)
        assert wait_until(lambda: len(rec.msgs(TARGETS)) >= 50, 10), "no targets through the relay"
        seen = relay.bytes()
    finally:
        relay.close()
    assert len(seen) > 20_000
    assert not [w for w in secret_words if w in seen]

    port = free_port()
    procs, plain = Procs(tmp_path), Sessions()
    relay = Relay(port)
    try:
        procs.start("router", "router", "--listen", f"tcp/127.0.0.1:{port}")
        assert procs.wait_log("router", "router listening", 20), procs.log("router")
        _, rec = watch(plain, BusOptions(mode="client", connect=[f"tcp/127.0.0.1:{relay.port}"]), TARGETS)
        pub = plain.open(BusOptions(mode="client", connect=[f"tcp/127.0.0.1:{port}"]), 5)
        assert wait_until(lambda: pub.put(TARGETS, m.encode(far_targets(1))) or rec.msgs(TARGETS), 10)
        seen = relay.bytes()
    finally:
        plain.close()
        relay.close()
        procs.stop()
    assert all(w in seen for w in secret_words), [w for w in secret_words if w not in seen]


def test_any_identity_may_stop_the_robot_only_a_commander_may_release_it(secure_robot):
    """The estop is the one command every authenticated identity may give (here the recorder,
    with the CLI); the legs hold. The viewer's release is dropped by the router (the CLI would
    refuse it first, so the viewer's session puts it itself): the legs still hold. The
    planner's release lets them go."""
    prof, rec, sessions = secure_robot["prof"], secure_robot["rec"], secure_robot["sessions"]
    t0 = time.monotonic()
    r = quadarm("estop", "--reason", "pytest", "--secure", str(prof), "--identity", "recorder")
    assert "estop engaged" in r.stdout and "identity recorder" in r.stderr
    assert wait_until(lambda: all(any(s.status == "estop" for s in rec.msgs(m.LEG_STATE.of(n), t0)) for n in m.LEGS), 5), \
        {n: {s.status for s in rec.msgs(m.LEG_STATE.of(n), t0)} for n in m.LEGS}
    assert wait_until(lambda: any(t.mode == "halt" for t in rec.msgs(TARGETS, t0)), 5)

    r = quadarm("estop", "--release", "--secure", str(prof), "--identity", "viewer", check=False)
    assert r.returncode == 2 and "viewer may not release the estop" in r.stderr, r.stderr
    viewer = sessions.open(ident(prof, "viewer"), 5)
    t1 = time.monotonic()
    for _ in range(5):
        viewer.put(m.ESTOP_RELEASE.key, m.encode(m.Estop(source="viewer", reason="pytest")))
        time.sleep(0.05)
    time.sleep(1.0)
    assert not rec.msgs(m.ESTOP_RELEASE.key, t1), "the router let the viewer's release through"
    assert all({s.status for s in rec.msgs(m.LEG_STATE.of(n), t1 + 0.3)} == {"estop"} for n in m.LEGS), \
        {n: {s.status for s in rec.msgs(m.LEG_STATE.of(n), t1 + 0.3)} for n in m.LEGS}

    t2 = time.monotonic()
    r = quadarm("estop", "--release", "--secure", str(prof), "--identity", "planner")
    assert "estop released" in r.stdout
    assert wait_until(lambda: all(any(s.status == "ok" for s in rec.msgs(m.LEG_STATE.of(n), t2)) for n in m.LEGS), 5)
