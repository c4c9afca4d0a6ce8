"""The URDF export: every link and joint of the description, its limits, and its kinematics
composed from the XML alone against the leg's own forward kinematics (and rerun's URDF loader)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from core.messages import LEGS
from sim.urdf import to_urdf

from tests.conftest import SIGNS_AND_OFFSETS, robot_variant


@pytest.fixture(scope="module")
def urdf_text(robot):
    return to_urdf(robot)


@pytest.fixture(scope="module")
def tree(urdf_text):
    return ET.fromstring(urdf_text)


def _floats(s: str) -> np.ndarray:
    return np.array([float(v) for v in s.split()])


def _rot(axis, angle) -> np.ndarray:
    """Rodrigues: 4x4 rotation about a unit axis."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    return m


def _origin(el) -> np.ndarray:
    """4x4 of a URDF <origin> (absent: identity): translation, then Rz(y) Ry(p) Rx(r)."""
    o = el.find("origin")
    xyz = _floats(o.get("xyz", "0 0 0")) if o is not None else np.zeros(3)
    r, p, y = _floats(o.get("rpy", "0 0 0")) if o is not None else np.zeros(3)
    m = _rot([0, 0, 1], y) @ _rot([0, 1, 0], p) @ _rot([1, 0, 0], r)
    m[:3, 3] = xyz
    return m


def _chain_to(tree, link: str) -> list:
    """The joints from base_link down to ``link``, root first."""
    by_child = {j.find("child").get("link"): j for j in tree.iter("joint")}
    out = []
    while link in by_child:
        j = by_child[link]
        out.append(j)
        link = j.find("parent").get("link")
    assert link == "base_link"
    return out[::-1]


def _foot_body_mm(tree, leg: str, q) -> np.ndarray:
    m = np.eye(4)
    for j in _chain_to(tree, f"{leg}_foot"):
        m = m @ _origin(j)
        if j.get("type") == "revolute":
            idx = int(j.get("name")[-1]) - 1  # {leg}_t1 .. t3
            m = m @ _rot(_floats(j.find("axis").get("xyz")), q[idx])
    return m[:3, 3] * 1000.0


def test_every_link_and_joint(tree, robot):
    links = {l.get("name") for l in tree.iter("link")}
    joints = {j.get("name"): j for j in tree.iter("joint")}
    assert tree.get("name") == robot.name
    expected_links = {"base_link"} | {f"{n}_{s}" for n in LEGS for s in ("base", "link1", "link2", "link3", "foot")}
    assert links == expected_links
    expected_joints = {f"{n}_{s}" for n in LEGS for s in ("mount", "t1", "t2", "t3", "foot_joint")}
    assert set(joints) == expected_joints
    for j in joints.values():  # every joint's links exist: one tree rooted at base_link
        assert j.find("parent").get("link") in links and j.find("child").get("link") in links
    children = [j.find("child").get("link") for j in joints.values()]
    assert len(children) == len(set(children)) and "base_link" not in children
    # the body box and its mass from the description
    base = next(l for l in tree.iter("link") if l.get("name") == "base_link")
    box = base.find("visual/geometry/box")
    assert np.allclose(_floats(box.get("size")), robot.body.size_mm / 1000.0)
    assert np.allclose(_floats(base.find("visual/origin").get("xyz")), robot.body.box_center_mm / 1000.0)
    assert float(base.find("inertial/mass").get("value")) == pytest.approx(robot.body.mass_kg)
    for n in LEGS:
        foot = next(l for l in tree.iter("link") if l.get("name") == f"{n}_foot")
        assert foot.find("visual/geometry/sphere") is not None
        for k in (1, 2, 3):
            link = next(l for l in tree.iter("link") if l.get("name") == f"{n}_link{k}")
            assert link.findall("visual/geometry/cylinder")


def test_limits_and_mounts_are_the_description(tree, robot):
    joints = {j.get("name"): j for j in tree.iter("joint")}
    for n in LEGS:
        kin, mount = robot.legs[n], robot.mounts[n]
        for i, t in enumerate(("t1", "t2", "t3")):
            j = joints[f"{n}_{t}"]
            assert j.get("type") == "revolute"
            lim = j.find("limit")
            assert float(lim.get("lower")) == pytest.approx(kin.lo[i], abs=1e-12)
            assert float(lim.get("upper")) == pytest.approx(kin.hi[i], abs=1e-12)
            assert float(lim.get("velocity")) == pytest.approx(kin.rated_speed, abs=1e-12)
            assert np.linalg.norm(_floats(j.find("axis").get("xyz"))) == pytest.approx(1.0)
        mj = joints[f"{n}_mount"]
        assert mj.get("type") == "fixed"
        assert np.allclose(_floats(mj.find("origin").get("xyz")), mount.xyz / 1000.0, atol=1e-15)
        assert np.allclose(_floats(mj.find("origin").get("rpy")), [0.0, 0.0, mount.yaw], atol=1e-14)
        assert joints[f"{n}_foot_joint"].get("type") == "fixed"


@pytest.fixture(scope="module")
def other_robot(tmp_path_factory):
    """The seed robot with a chain that has joint signs and a constant offset."""
    return robot_variant(tmp_path_factory.mktemp("robot"), SIGNS_AND_OFFSETS)


@pytest.mark.parametrize("which", ["seed", "signs and offsets"])
def test_forward_kinematics_from_the_xml(which, robot, other_robot):
    robot = robot if which == "seed" else other_robot
    tree = ET.fromstring(to_urdf(robot))
    rng = np.random.default_rng(7)
    for n in LEGS:
        kin, mount = robot.legs[n], robot.mounts[n]
        q = rng.uniform(kin.lo, kin.hi, (25, 3))
        q = np.vstack([q, kin.lo, kin.hi, np.zeros(3), kin.home])
        got = np.array([_foot_body_mm(tree, n, qi) for qi in q])
        want = mount.to_body(kin.forward(q))
        assert np.abs(got - want).max() < 1e-6, n  # mm


def test_rerun_loads_it_and_agrees(tmp_path, urdf_text, robot):
    import rerun as rr

    path = tmp_path / "robot.urdf"
    path.write_text(urdf_text)
    t = rr.urdf.UrdfTree.from_file_path(path)
    assert t.name == robot.name
    assert len(t.joints()) == 5 * len(LEGS)

    def matrix(tr) -> np.ndarray:
        x, y, z, w = tr.quaternion.as_arrow_array().to_pylist()[0]
        m = np.eye(4)
        m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
        m[:3, 3] = tr.translation.as_arrow_array().to_pylist()[0]
        return m

    rng = np.random.default_rng(3)
    for n in LEGS:
        kin, mount = robot.legs[n], robot.mounts[n]
        j = t.get_joint_by_name(f"{n}_t2")
        assert j.limit_lower == pytest.approx(kin.lo[1]) and j.limit_upper == pytest.approx(kin.hi[1])
        assert j.limit_velocity == pytest.approx(kin.rated_speed)
        for q in rng.uniform(kin.lo, kin.hi, (5, 3)):
            m = np.eye(4)
            for name, value in [(f"{n}_mount", 0.0), (f"{n}_t1", q[0]), (f"{n}_t2", q[1]), (f"{n}_t3", q[2]), (f"{n}_foot_joint", 0.0)]:
                tr = t.get_joint_by_name(name).compute_transform(float(value))
                m = m @ matrix(tr)
            want = mount.to_body(kin.forward(q))
            # rerun's transforms are float32: about 1e-7 of 0.2 m
            assert np.abs(m[:3, 3] * 1000.0 - want).max() < 1e-3, n


def test_rerun_logs_every_visual(tmp_path, urdf_text, tree, robot):
    import rerun as rr

    path = tmp_path / "robot.urdf"
    path.write_text(urdf_text)
    stream = rr.RecordingStream("quadarm-test-urdf")
    stream.save(str(tmp_path / "urdf.rrd"))
    stream.log_file_from_path(path, static=True)
    stream.flush()
    stream.disconnect()
    entities = {c.entity_path for c in rr.chunk.RrdReader(tmp_path / "urdf.rrd").stream().to_chunks()}
    want = {f"/{robot.name}/visual_geometries/{link.get('name')}/visual_{i}"
            for link in tree.iter("link") for i in range(len(link.findall("visual")))}
    assert want and want <= entities
