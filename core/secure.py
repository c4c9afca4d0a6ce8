"""The locked bus: mutual TLS, a password per node and the router's access list.

``quadarm secure init DIR`` writes a profile: a CA, one key and certificate per node identity
(:data:`IDENTITIES`, plus the router's own, valid for the endpoint's host, the names given with
``--san`` and localhost), a
credentials file (``user:password`` lines, mode 0600: the router's dictionary, and the password
each node presents) and the router's zenoh config, whose access list is derived from who
publishes and who reads each topic in :mod:`core.messages` (a topic with no publisher is an
error here, so a new topic cannot be forgotten).

With ``--secure DIR --identity NAME`` a session is a client over TLS only: it connects to the
profile's router (or ``--connect``), listens on nothing, scouting and gossip off. The profile is
only a lock when every node is such a client: a peer-mode session would connect to other
peers directly, round the router's TLS and access list (seen: a leg spoofing another's topic got through), so ``--secure`` refuses
``--mode peer`` and ``--listen``.

A profile for a class of robots (``secure init DIR --robots rex,ada``) has those identities once
per robot, named ``ROBOT/ROLE`` (``rex/planner``, ``rex/leg-fl``, ..., ``rex/teleop``), and one
``recorder`` and ``viewer`` for the teacher, which read every robot. Each robot's keys live under
its namespace (``rex/quadarm/...``, `core.messages.key_in`) and the access list gives each robot's
identities that robot's keys only: ``ada/teleop`` cannot command rex. Anyone may put on any
robot's estop (a stop must always get through). A session of a robot's identity is in that
robot's namespace without being told.

Layout of DIR::

    profile.json        endpoint, identities (and robots, for a class)
    ca.pem  ca.key      the CA (keep ca.key off the robot)
    certs/NAME.pem  keys/NAME.key   one per identity, and router (certs/rex/planner.pem for a class)
    credentials         NAME:PASSWORD lines (0600)
    router.json5        the router's zenoh config (access list included)
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path

from core import messages as m

DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7448"
ROUTER = "router"
EVERYONE = "*"  # every authenticated identity (engaging the estop: a stop must always get through)
NODES = "nodes"  # every identity but the read-only ones
READ_ALL = ("recorder", "viewer")  # read everything, publish nothing but an estop engage
IDENTITIES = ("planner", *(f"leg-{n}" for n in m.LEGS), *(f"bridge-{n}" for n in m.LEGS), "recorder", "viewer", "teleop", "ros2")
# identities with another's rights to publish, that read their robot's whole bus: the ROS 2
# adapter (quadarm ros2) commands and releases as teleop does, and reads joints, odometry, events
RIGHTS_OF = {"ros2": "teleop"}
ROBOT_ROLES = tuple(i for i in IDENTITIES if i not in READ_ALL)  # what each robot of a class has of its own
ROBOT_SEP = "/"  # a class's identity: ROBOT/ROLE (rex/planner), as its keys are ROBOT/quadarm/...
# liveliness tokens beyond quadarm/alive/<identity with - as />: the CLI's own nodes
EXTRA_ALIVE = {"teleop": ("estop", "cli/*")}


class SecureError(ValueError):
    """A profile that is missing, incomplete, or used in a way that would not be locked."""


# --- who may do what (derived from core.messages) ---------------------------------------------


def identities(robots=None) -> tuple[str, ...]:
    """The identities of a profile: :data:`IDENTITIES` for one robot with no namespace, or for
    a class of robots ROBOT/ROLE for each robot and role, then the teacher's recorder and viewer."""
    if not robots:
        return IDENTITIES
    return (*(identity_of(r, role) for r in robots for role in ROBOT_ROLES), *READ_ALL)


def identity_of(robot: str | None, role: str) -> str:
    """The identity of a robot's node or teleop (``role``: planner, leg-fl, ..., teleop):
    the role itself for the robot with no namespace, ROBOT/ROLE in a class's profile."""
    return role if robot is None else f"{robot}{ROBOT_SEP}{role}"


def robot_of(ident: str) -> str | None:
    """The robot a class's identity belongs to (rex/planner -> rex); None for a shared one."""
    robot, sep, _ = ident.rpartition(ROBOT_SEP)
    return robot if sep else None


def _expand(topic: m.Topic, who: str, robot: str | None, everyone: tuple[str, ...]) -> list[tuple[str, str]]:
    """(identity, key) pairs a topic's publisher/subscriber entry stands for, for the robot
    ``robot`` (None: the one robot of a profile with no namespace)."""
    def key(k: str) -> str:
        return m.key_in(robot, k)

    if who == EVERYONE:  # in a class, anyone may do it to any robot (the estop)
        return [(i, m.key_in(m.ANY_ROBOT if robot is not None else None, topic.wildcard)) for i in everyone]
    if who == NODES:
        return [(identity_of(robot, i), key(topic.wildcard)) for i in ROBOT_ROLES]
    if "{leg}" in who:
        if "{leg}" in topic.key:
            return [(identity_of(robot, who.format(leg=n)), key(topic.of(n))) for n in m.LEGS]
        return [(identity_of(robot, who.format(leg=n)), key(topic.key)) for n in m.LEGS]
    return [(identity_of(robot, who), key(topic.wildcard))]


@dataclass
class Grants:
    publish: dict[str, list[str]]
    subscribe: dict[str, list[str]]
    alive: dict[str, list[str]]


def grants(topics=None, robots=None) -> Grants:
    """Per identity: the keys it may publish, subscribe to, and declare liveliness tokens on;
    for one robot with no namespace, or with ``robots`` for each robot of a class (each in its
    own namespace, the recorder and viewer reading them all)."""
    topics = m.TOPICS if topics is None else topics
    ids = identities(robots)
    pub: dict[str, list[str]] = {i: [] for i in ids}
    sub: dict[str, list[str]] = {i: [] for i in ids}
    for robot in robots or (None,):
        for t in topics:
            if not t.publishers:
                raise SecureError(f"topic {t.key} has no publisher in core/messages.py: say who publishes it "
                                  "(Topic(..., publishers=(...))) so the access list can be derived")
            for field_, table in (("publishers", pub), ("subscribers", sub)):
                for who in getattr(t, field_):
                    for ident, key in _expand(t, who, robot, ids):
                        if ident not in table:
                            raise SecureError(f"topic {t.key}: {field_} names {ident!r}, not an identity ({', '.join(ids)})")
                        if key not in table[ident]:
                            table[ident].append(key)
    for robot in robots or (None,):
        for role, like in RIGHTS_OF.items():
            pub[identity_of(robot, role)] = list(pub[identity_of(robot, like)])
            sub[identity_of(robot, role)] = [m.key_in(robot, "quadarm/**")]
    for i in READ_ALL:
        sub[i] = _everywhere(["quadarm/**"], robots)

    def alive_of(i: str) -> list[str]:
        robot, role = robot_of(i), i.rpartition(ROBOT_SEP)[2]
        keys = [m.ALIVE.format(node=role.replace("-", "/", 1))] + [m.ALIVE.format(node=x) for x in EXTRA_ALIVE.get(role, ())]
        return [m.key_in(robot, k) for k in keys] if robot is not None else _everywhere(keys, robots)

    return Grants(pub, sub, {i: alive_of(i) for i in ids})


def may_publish(profile_dir, ident: str, topic: m.Topic) -> bool:
    """Whether the access list of the profile in ``profile_dir`` lets identity ``ident`` publish on
    ``topic`` (its robot's key of it)."""
    prof = Profile.load(profile_dir)
    return m.key_in(robot_of(ident), topic.wildcard) in grants(robots=prof.robots or None).publish.get(ident, [])


def _everywhere(keys: list[str], robots) -> list[str]:
    """Keys as they are for the robot with no namespace and, in a class's profile, for every robot."""
    return list(keys) + ([m.key_in(m.ANY_ROBOT, k) for k in keys] if robots else [])


def access_control(enabled: bool = True, robots=None) -> dict:
    """The router's access_control section (zenoh 1.10 shape), for one robot or with
    ``robots`` for a class. Subscribing (ingress declare_subscriber) and receiving (egress
    put/delete) are separate rules: one rule allows every listed message in every listed flow."""
    g = grants(robots=robots)
    ids = identities(robots)
    rules: list[dict] = []
    policies: list[dict] = []
    subjects = [{"id": f"s-{i}", "cert_common_names": [i], "usernames": [i]} for i in ids]

    def rule(rid, flows, messages, keys):
        rules.append({"id": rid, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": keys})
        return rid

    common = [
        # a publisher learns where the subscribers are (declare_publisher sends nothing otherwise)
        rule("see-subscribers", ["egress"], ["declare_subscriber"], _everywhere(["quadarm/**"], robots)),
        # liveliness: everyone may watch who is alive
        rule("watch-alive", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], _everywhere(["quadarm/alive/**"], robots)),
        rule("see-alive", ["egress"], ["liveliness_token", "declare_liveliness_subscriber", "reply"],
             _everywhere(["quadarm/alive/**"], robots)),
        # the estop latch (Node.latch): answer and ask whether it is engaged; anyone may engage it anyway,
        # and a latch answer can only engage (a release is never latched)
        rule("estop-latch", ["ingress", "egress"], ["declare_queryable", "query", "reply"],
             [m.key_in(m.ANY_ROBOT, m.ESTOP_ENGAGE.key)] if robots else [m.ESTOP_ENGAGE.key]),
    ]
    policies.append({"id": "everyone", "subjects": [s["id"] for s in subjects], "rules": common})
    for i in ids:
        rs = [rule(f"{i}-alive", ["ingress"], ["liveliness_token"], g.alive[i])]
        if g.publish[i]:
            rs.append(rule(f"{i}-publish", ["ingress"], ["put", "delete"], g.publish[i]))
        if g.subscribe[i]:
            rs.append(rule(f"{i}-subscribe", ["ingress"], ["declare_subscriber"], g.subscribe[i]))
            rs.append(rule(f"{i}-receive", ["egress"], ["put", "delete"], g.subscribe[i]))
        policies.append({"id": i, "subjects": [f"s-{i}"], "rules": rs})
    return {"enabled": enabled, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# --- the profile on disk -------------------------------------------------------------------------


@dataclass
class Profile:
    dir: Path
    endpoint: str
    identities: tuple[str, ...]
    robots: tuple[str, ...] = ()  # a class's robots (each identity ROBOT/ROLE); empty: one robot, no namespace

    @classmethod
    def load(cls, d) -> "Profile":
        d = Path(d).resolve()
        f = d / "profile.json"
        if not f.exists():
            raise SecureError(f"{d} is not a secure profile (no profile.json): create one with `quadarm secure init {d}`")
        data = json.loads(f.read_text())
        return cls(d, data["endpoint"], tuple(data["identities"]), tuple(data.get("robots", ())))

    def json(self, endpoint: str | None = None) -> str:
        data = {"endpoint": endpoint or self.endpoint, "identities": list(self.identities)}
        if self.robots:
            data["robots"] = list(self.robots)
        return json.dumps(data, indent=2) + "\n"

    def namespace(self, ident: str, namespace: str | None) -> str | None:
        """The namespace a session of identity ``ident`` is in: a class's robot identity is in
        its robot's (and refuses another), the recorder and viewer in the one asked for.
        A profile for one robot has no namespace."""
        if not self.robots:
            if namespace is not None:
                raise SecureError(f"the profile {self.dir} is for one robot with no namespace: --namespace {namespace} needs "
                                  f"a profile for a class (quadarm secure init DIR --robots {namespace},...)")
            return None
        robot = robot_of(ident)
        if robot is not None and namespace is not None and namespace != robot:
            raise SecureError(f"identity {ident} is robot {robot}'s: it cannot be --namespace {namespace} "
                              f"(use {identity_of(namespace, ident.rpartition(ROBOT_SEP)[2])} for robot {namespace})")
        return robot if robot is not None else namespace

    @property
    def ca(self) -> Path:
        return self.dir / "ca.pem"

    def cert(self, ident: str) -> Path:
        return self.dir / "certs" / f"{ident}.pem"

    def key(self, ident: str) -> Path:
        return self.dir / "keys" / f"{ident}.key"

    @property
    def credentials(self) -> Path:
        return self.dir / "credentials"

    @property
    def router_config(self) -> Path:
        return self.dir / "router.json5"

    def password(self, ident: str) -> str:
        for line in self.credentials.read_text().splitlines():
            user, sep, pw = line.partition(":")
            if sep and user == ident:
                return pw
        raise SecureError(f"no password for identity {ident!r} in {self.credentials}")

    def check_identity(self, ident: str | None) -> str:
        if not ident:
            raise SecureError("--secure needs --identity NAME (one of: " + ", ".join(self.identities) + ")")
        if ident not in self.identities:
            raise SecureError(f"no identity {ident!r} in the profile {self.dir} (identities: {', '.join(self.identities)})")
        for p in (self.cert(ident), self.key(ident), self.ca, self.credentials):
            if not p.exists():
                raise SecureError(f"the profile {self.dir} is incomplete: {p} is missing")
        return ident


def _write_private(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _certs(d: Path, idents: tuple[str, ...], days: int, router_names: list[str]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    until = now + datetime.timedelta(days=days)

    def pem_key(k) -> bytes:
        return k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "quadarm"),
                         x509.NameAttribute(NameOID.COMMON_NAME, f"quadarm bus CA {secrets.token_hex(4)}")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_private(d / "ca.key", pem_key(ca_key))
    for ident in (*idents, ROUTER):
        k = ec.generate_private_key(ec.SECP256R1())
        san = [x509.IPAddress(ipaddress.ip_address(n)) if _is_ip(n) else x509.DNSName(n) for n in router_names] \
            if ident == ROUTER else [x509.DNSName(ident)]
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "quadarm"),
                                         x509.NameAttribute(NameOID.COMMON_NAME, ident)]))
                .issuer_name(ca_name).public_key(k.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(until)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(san), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (d / "certs" / f"{ident}.pem").parent.mkdir(parents=True, exist_ok=True)
        (d / "certs" / f"{ident}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(d / "keys" / f"{ident}.key", pem_key(k))


def write_router_config(d, endpoint: str | None = None, access: bool = True) -> Path:
    """(Re)write DIR/router.json5 (and the profile's endpoint); ``access=False`` turns the access
    list off (only for showing what it stops)."""
    d = Path(d).resolve()
    prof = Profile.load(d)
    endpoint = endpoint or prof.endpoint
    _check_tls(endpoint)
    check_router_covers(prof, endpoint)
    (d / "profile.json").write_text(prof.json(endpoint))
    cfg = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": str(prof.ca), "listen_certificate": str(prof.cert(ROUTER)),
                             "listen_private_key": str(prof.key(ROUTER)), "enable_mtls": True}},
            "auth": {"usrpwd": {"dictionary_file": str(prof.credentials)}},
        },
        "access_control": access_control(access, prof.robots or None),
    }
    out = prof.router_config
    out.write_text("// quadarm secure profile: the router's zenoh config, generated by `quadarm secure init`\n"
                   "// from core/messages.py (who publishes and reads each topic). Do not edit: regenerate.\n"
                   + json.dumps(cfg, indent=2) + "\n")
    return out


def init(d, endpoint: str = DEFAULT_SECURE_ENDPOINT, days: int = 3650, force: bool = False,
         robots: tuple[str, ...] | list[str] = (), san: tuple[str, ...] = ()) -> Profile:
    """Create a profile in DIR (refuses to overwrite one unless force): for one robot with no
    namespace, or with ``robots`` (namespaces) for a class of robots on one router. The
    router's certificate is valid for the endpoint's host (what the nodes dial), every name in
    ``san`` (IP addresses or DNS names: the router's other addresses and names) and localhost /
    127.0.0.1."""
    _check_tls(endpoint)
    host = endpoint_host(endpoint)
    if _is_ip(host) and ipaddress.ip_address(host).is_unspecified:
        raise SecureError(f"--endpoint {endpoint}: the profile's endpoint is the address the nodes dial, not {host}; give the "
                          "router's address on the network (to listen on every interface, run the router with "
                          "--listen tls/0.0.0.0:PORT and name its addresses with --san)")
    names = _router_names(host, san)
    robots = check_robots(robots)
    ids = identities(robots)
    grants(robots=robots)  # fail before writing anything if a topic has no owner
    d = Path(d).resolve()
    if (d / "profile.json").exists() and not force:
        raise SecureError(f"{d} already holds a profile (--force replaces it: new CA, new keys, new passwords)")
    d.mkdir(parents=True, exist_ok=True)
    _certs(d, ids, days, names)
    _write_private(d / "credentials", "".join(f"{i}:{secrets.token_urlsafe(24)}\n" for i in ids).encode())
    (d / "profile.json").write_text(Profile(d, endpoint, ids, robots).json())
    write_router_config(d, endpoint)
    return Profile.load(d)


def check_robots(robots) -> tuple[str, ...]:
    """A class's robot names: each a namespace (`core.messages.check_namespace`), each once."""
    out: list[str] = []
    for r in robots:
        try:
            m.check_namespace(r)
        except ValueError as e:
            raise SecureError(f"robot {e}") from None
        if r in out:
            raise SecureError(f"robot {r!r} is named twice")
        out.append(r)
    return tuple(out)


# --- sessions ------------------------------------------------------------------------------------


def _check_tls(endpoint: str) -> None:
    if not endpoint.startswith("tls/"):
        raise SecureError(f"the secure profile speaks TLS only: {endpoint!r} is not a tls/HOST:PORT endpoint")


def endpoint_host(endpoint: str) -> str:
    """The host of a zenoh endpoint (``tls/10.0.0.2:7448`` -> ``10.0.0.2``, ``tls/[::1]:7448`` ->
    ``::1``; a zenoh endpoint may end in ``#config`` or ``?metadata``).

    >>> endpoint_host("tls/robot.local:7448"), endpoint_host("tls/[fe80::1]:7448#iface=eth0")
    ('robot.local', 'fe80::1')
    """
    addr = endpoint.partition("/")[2].split("#", 1)[0].split("?", 1)[0]
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SecureError(f"{endpoint!r} is not a PROTOCOL/HOST:PORT endpoint")
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


_DNS_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")


def _router_names(host: str, san: tuple[str, ...]) -> list[str]:
    """The router certificate's subjectAltNames: the endpoint's host, then san, then localhost
    and 127.0.0.1 (each once); every one a valid IP address or DNS name."""
    names: list[str] = []
    for n in (host, *san, "localhost", "127.0.0.1"):
        n = n.strip().lower() if not _is_ip(n.strip()) else str(ipaddress.ip_address(n.strip()))
        if not _is_ip(n) and not (len(n) <= 253 and all(_DNS_LABEL.fullmatch(p) for p in n.split("."))):
            raise SecureError(f"{n!r} (the endpoint's host or a --san) is neither an IP address nor a DNS name "
                              "(letters, digits, '-' and '.')")
        if n not in names:
            names.append(n)
    return names


def router_names(prof: "Profile") -> list[str] | None:
    """What the router's certificate is valid for (its subjectAltNames, as ``DNS:name`` and
    ``IP:address``); None when the profile holds no router certificate (a copy for one node)."""
    from cryptography import x509

    path = prof.cert(ROUTER)
    if not path.exists():
        return None
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [f"DNS:{n.value}" if isinstance(n, x509.DNSName) else f"IP:{n.value}" for n in san
            if isinstance(n, (x509.DNSName, x509.IPAddress))]


def check_router_covers(prof: "Profile", endpoint: str) -> None:
    """Refuse an endpoint whose host the router's certificate is not valid for: TLS would
    refuse every connection with a misleading "Unable to connect"."""
    names = router_names(prof)
    if names is None:
        return
    host = endpoint_host(endpoint)
    want = f"IP:{ipaddress.ip_address(host)}" if _is_ip(host) else f"DNS:{host.lower()}"
    if want not in names:
        raise SecureError(f"the router's certificate ({prof.cert(ROUTER)}) is valid for {', '.join(names)}, not for {host} "
                          f"({endpoint}): TLS would refuse the connection; make the profile with "
                          f"`quadarm secure init DIR --endpoint tls/{host}:PORT` (or add `--san {host}`)")


def show(d) -> list[str]:
    """What a profile holds, for a person: its endpoint, what the router's certificate is valid
    for (and until when), and each identity with its certificate and what it may publish."""
    from cryptography import x509

    prof = Profile.load(d)
    g = grants(robots=prof.robots or None)
    out = [f"profile {prof.dir}", f"endpoint {prof.endpoint} (the nodes dial it; the router listens on it)"]
    names = router_names(prof)
    if names is None:
        out.append("router certificate: not in this copy of the profile")
    else:
        c = x509.load_pem_x509_certificate(prof.cert(ROUTER).read_bytes())
        out.append(f"router certificate valid for: {', '.join(names)} (until {c.not_valid_after_utc:%Y-%m-%d})")
        try:
            check_router_covers(prof, prof.endpoint)
        except SecureError:
            out.append(f"  WARNING: not valid for the endpoint's host {endpoint_host(prof.endpoint)}: no node can connect")
    out.append("identities:")
    for i in prof.identities:
        if prof.cert(i).exists():
            c = x509.load_pem_x509_certificate(prof.cert(i).read_bytes())
            cn = c.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value
            cert = f"certificate CN {cn}, until {c.not_valid_after_utc:%Y-%m-%d}" + ("" if prof.key(i).exists() else ", NO KEY")
        else:
            cert = "no certificate in this copy"
        out.append(f"  {i}: {cert}; may publish: {', '.join(g.publish.get(i, [])) or 'nothing'}")
    return out


def check_options(opts) -> None:
    """Refuse what would get round the lock."""
    if opts.mode != "client":
        raise SecureError(f"--secure runs nodes as clients of the router only; --mode {opts.mode} is refused "
                          "(peers connect to each other directly, round the router's TLS and access list)")
    if opts.listen:
        raise SecureError("--secure with --listen is refused: in the secure profile only the router listens (quadarm router --secure DIR)")
    if opts.config_file:
        raise SecureError("--secure with --zenoh-config is refused: the profile decides the session's config")
    for e in opts.connect:
        _check_tls(e)


def session_namespace(opts) -> str | None:
    """The namespace of a session on the locked bus: a class's robot identity's own robot, or
    the one asked for (``opts.namespace``); refuses a namespace the identity cannot use."""
    prof = Profile.load(opts.secure)
    return prof.namespace(prof.check_identity(opts.identity), opts.namespace)


def client_config(opts, announce: bool = True):
    """The zenoh config of a node's session on the locked bus."""
    import zenoh

    check_options(opts)
    prof = Profile.load(opts.secure)
    ident = prof.check_identity(opts.identity)
    prof.namespace(ident, opts.namespace)
    connect = list(opts.connect) or [prof.endpoint]
    for e in connect:
        check_router_covers(prof, e)
    cfg = zenoh.Config()
    for k, v in {
        "mode": "client",
        "connect/endpoints": connect,
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tls": {"root_ca_certificate": str(prof.ca), "connect_certificate": str(prof.cert(ident)),
                               "connect_private_key": str(prof.key(ident)), "enable_mtls": True},
        "transport/auth/usrpwd": {"user": ident, "password": prof.password(ident)},
    }.items():
        cfg.insert_json5(k, json.dumps(v))
    if announce:
        g = grants(robots=prof.robots or None)
        print(f"quadarm: secure bus: identity {ident} via {', '.join(connect)}; may publish: "
              + (", ".join(g.publish[ident]) or "nothing"), file=sys.stderr, flush=True)
    return cfg


def router_config(opts):
    """The router's config from the profile; --listen may move it to another tls/ endpoint."""
    import zenoh

    if opts.connect:
        raise SecureError("router --secure with --connect is refused: the secure router only listens")
    if opts.config_file:
        raise SecureError("--secure with --zenoh-config is refused: the profile decides the router's config")
    prof = Profile.load(opts.secure)
    cfg = zenoh.Config.from_file(str(prof.router_config))
    # the paths as they are now (the profile may have been moved since it was written)
    cfg.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate": str(prof.ca), "listen_certificate": str(prof.cert(ROUTER)),
        "listen_private_key": str(prof.key(ROUTER)), "enable_mtls": True}))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(prof.credentials)))
    listen = list(opts.listen) or json.loads(cfg.get_json("listen/endpoints")) or [prof.endpoint]
    for e in listen:
        _check_tls(e)
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    return cfg, listen, json.loads(cfg.get_json("access_control/enabled"))
