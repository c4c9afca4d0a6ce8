"""From parts to a standing robot (docs/hardware.md): the wiring picture, drawn from the robot
description (the same servo pins firmware/gen_config.py compiles into each board), and udev
rules that give each leg's board a stable name (/dev/quadarm-fl ...) by its USB serial number.

    quadarm hardware wiring --out docs/wiring.svg
    quadarm hardware udev --serial fl=A10KZ3 --serial fr=... > 99-quadarm.rules
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from core import messages as m

# An SG90-class servo draws about 650 mA stalled at 4.8 V (a leg pushing on the floor or on its
# end stop is near stall), and is rated for 4.8 V to 6 V.
SERVO_STALL_A = 0.65
SERVO_VOLTS = (4.8, 6.0)
ROLES = {"t1": "base", "t2": "middle", "t3": "tip"}  # docs/seed.md: base, middle and tip servo
LEG_NAMES = {"fl": "front left", "fr": "front right", "rl": "rear left", "rr": "rear right"}
UDEV_RULES_FILE = "/etc/udev/rules.d/99-quadarm.rules"
# the GY-521 (MPU-6050) on a board's I2C pins; its own regulator takes 3.3-5 V on VCC
IMU_WIRES = (("VCC", "5V"), ("GND", "GND"), ("SDA", "A4"), ("SCL", "A5"))
_UDEV_VALUE = re.compile(r"[A-Za-z0-9._:+-]+")


class HardwareError(ValueError):
    pass


def device_path(leg: str) -> str:
    return f"/dev/quadarm-{leg}"


# --- what goes where, from the description --------------------------------------------------------


@dataclass(frozen=True)
class ServoWire:
    joint: str  # t1, t2, t3
    role: str  # base, middle, tip
    pin: int  # the board's digital pin (Arduino numbering) of its signal wire


@dataclass(frozen=True)
class Wiring:
    robot: str
    legs: dict[str, tuple[ServoWire, ...]]  # leg -> its three servos, in joint order
    mounts: dict[str, tuple[float, float, float]]  # leg -> (x mm, y mm, yaw rad) in the body frame
    body_mm: tuple[float, float]  # body box length (x), width (y)
    imu: tuple[str, int] | None = None  # the description's [imu]: (the leg whose board has it, I2C address)

    @property
    def servos(self) -> int:
        return sum(len(w) for w in self.legs.values())

    @property
    def supply_a(self) -> float:
        """What the servo supply must deliver: every servo stalled at once."""
        return self.servos * SERVO_STALL_A


def wiring(robot) -> Wiring:
    """Each leg's servo pins from a Robot (gait/robot.py), as the firmware gets them.

    >>> from gait.robot import Robot
    >>> w = wiring(Robot.load()); [(s.joint, s.pin) for s in w.legs["fl"]], w.servos, round(w.supply_a, 2)
    ([('t1', 5), ('t2', 6), ('t3', 3)], 12, 7.8)
    """
    legs = {n: tuple(ServoWire(j.name, ROLES.get(j.name, j.name), j.pin) for j in robot.legs[n].servos.joints) for n in m.LEGS}
    mounts = {n: (float(robot.mounts[n].xyz[0]), float(robot.mounts[n].xyz[1]), float(robot.mounts[n].yaw)) for n in m.LEGS}
    imu = robot.spec.imu
    return Wiring(robot.name, legs, mounts, (float(robot.body.size_mm[0]), float(robot.body.size_mm[1])),
                  (imu.leg, imu.address) if imu is not None else None)


# --- the picture ------------------------------------------------------------------------------------

_SIGNAL, _PLUS, _GND, _USB, _I2C = "#e08000", "#d01010", "#503020", "#2050c0", "#208040"


def draw(w: Wiring, out: str | Path) -> None:
    """The wiring picture: the whole robot seen from above (boards, hub, computer, the servo
    supply and its rails), then one panel per leg (each servo's three wires). SVG (text kept as
    text, no date: the same description gives the same file) or PNG by the file name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "quadarm-wiring", "font.size": 9}):
        fig = plt.figure(figsize=(15, 9.5))
        grid = fig.add_gridspec(2, 1, height_ratios=[1.55, 1], hspace=0.02)
        top = grid[0].subgridspec(1, 2, width_ratios=[1.9, 1], wspace=0.03)
        _draw_robot(fig.add_subplot(top[0, 0]), w)
        _draw_power(fig.add_subplot(top[0, 1]), w)
        legs = grid[1].subgridspec(1, len(m.LEGS), wspace=0.04)
        for i, n in enumerate(m.LEGS):
            _draw_leg(fig.add_subplot(legs[0, i]), w, n)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, metadata={"Date": None} if out.suffix == ".svg" else None, bbox_inches="tight")
        plt.close(fig)


def _box(ax, x, y, wd, ht, text, color="#f4f4f4", edge="#333333", **kw):
    from matplotlib.patches import FancyBboxPatch

    ax.add_patch(FancyBboxPatch((x - wd / 2, y - ht / 2), wd, ht, boxstyle="round,pad=0.02,rounding_size=4",
                                facecolor=color, edgecolor=edge, linewidth=1.2))
    ax.text(x, y, text, ha="center", va="center", **kw)


def pins_text(wires) -> str:
    return "  ".join(f"D{s.pin} {s.joint}" for s in wires)


def _draw_robot(ax, w: Wiring) -> None:
    """Top view, forward up: screen (u, v) = (-y, x) of the body frame, in mm."""
    from matplotlib.patches import Rectangle

    ax.set_gid("robot")
    ax.set_title(f"{w.robot} from above (forward is up): {len(w.legs)} boards on USB, {w.servos} servos\n"
                 "(drawn from the robot description by `quadarm hardware wiring`)", fontsize=10)
    length, width = w.body_mm
    ax.add_patch(Rectangle((-width / 2, -length / 2), width, length, facecolor="#e8e0d0", edgecolor="#555555"))
    ax.text(0, 0, "body\n(frame)", ha="center", va="center")
    top = length / 2 + 110  # the USB lines run above the robot to the hub
    for n in m.LEGS:
        x, y, _ = w.mounts[n]
        u, v = -y, x
        side = 1 if u > 0 else -1
        bu, bv = u + side * 215, v + (30 if v > 0 else -30)
        ax.plot([u, u + side * 40], [v, v], color="#555555", linewidth=5, solid_capstyle="round")  # the leg, sideways
        ax.plot([u], [v], "o", color="#333333")
        _box(ax, u + side * 72, v, 58, 34, f"leg {n}\n{len(w.legs[n])} servos", color="#ffffff", fontsize=8)
        _box(ax, bu, bv, 150, 56, f"board {n} ({LEG_NAMES[n]})\n{device_path(n)}\n{pins_text(w.legs[n])}",
             color="#dfeadf", fontsize=8)
        ax.plot([u + side * 101, bu - side * 75], [v, bv], color=_SIGNAL, linewidth=2)  # its three signal wires
        ax.plot([bu + side * 75, bu + side * 100, bu + side * 100], [bv, bv, top], color=_USB, linewidth=1.2)
    edge = max(-w.mounts[n][1] for n in m.LEGS) + 315
    ax.plot([-edge, edge], [top, top], color=_USB, linewidth=1.2)
    _box(ax, -edge + 20, top + 45, 225, 40, "powered USB hub\n(each board's 5 V and serial line)", color="#dde4f6", fontsize=8)
    ax.plot([-edge, -edge], [top, top + 25], color=_USB, linewidth=1.2)
    ax.plot([-edge + 132, -edge + 160], [top + 45, top + 45], color=_USB, linewidth=1.2)
    _box(ax, -edge + 300, top + 45, 280, 40, "computer (Raspberry Pi class)\nquadarm walk --mcu /dev/quadarm-fl,...",
         color="#dde4f6", fontsize=8)
    ax.plot([], [], color=_SIGNAL, label="servo signal")
    ax.plot([], [], color=_USB, label="USB")
    ax.legend(loc="lower center", fontsize=8, frameon=False, ncol=2)
    ax.set_aspect("equal")
    ax.set_xlim(-edge - 100, edge + 25)
    ax.set_ylim(-length / 2 - 110, top + 75)
    ax.axis("off")


def _draw_power(ax, w: Wiring) -> None:
    """The servo supply's two rails to every servo, and every board's ground onto them."""
    ax.set_gid("power")
    ax.set_title("power: the servos' own supply, one common ground", fontsize=10)
    _box(ax, 0, 100, 230, 44, f"servo supply {SERVO_VOLTS[0]:g}-{SERVO_VOLTS[1]:g} V, >= {math.ceil(w.supply_a)} A\n"
         f"({w.servos} servos x {SERVO_STALL_A * 1000:.0f} mA stalled = {w.supply_a:.1f} A)", color="#f6dede", fontsize=8)
    rows = list(m.LEGS)
    y0, dy = 40, -38
    bottom = y0 + dy * (len(rows) - 1)
    ax.plot([-60, -60], [78, bottom], color=_PLUS, linewidth=3)
    ax.plot([-40, -40], [78, bottom - 14], color=_GND, linewidth=3)
    ax.text(-64, y0 + 16, "+", color=_PLUS, ha="right", fontsize=11, fontweight="bold")
    ax.text(-36, y0 + 16, "GND", color=_GND, ha="left", fontsize=8, fontweight="bold")
    for i, n in enumerate(rows):
        y = y0 + dy * i
        ax.plot([-60, 40], [y, y], color=_PLUS, linewidth=1.2)
        ax.plot([-40, 40], [y - 6, y - 6], color=_GND, linewidth=1.2)
        _box(ax, 75, y - 3, 70, 22, f"leg {n}: {len(w.legs[n])} servos", color="#ffffff", fontsize=8)
        ax.plot([-40, -110], [y - 14, y - 14], color=_GND, linewidth=1.0, linestyle="--")
        _box(ax, -140, y - 14, 56, 16, f"board {n} GND", color="#dfeadf", fontsize=7)
    ax.text(-175, bottom - 40, "The boards take 5 V from USB only: the servo + never touches a board's 5 V pin.\n"
            "Their grounds join the servo GND, or the signal wires have no return.", fontsize=7, ha="left")
    ax.set_aspect("equal")
    ax.set_xlim(-180, 125)
    ax.set_ylim(bottom - 50, 130)
    ax.axis("off")


def _draw_leg(ax, w: Wiring, leg: str) -> None:
    ax.set_gid(f"leg-{leg}")
    ax.set_title(f"leg {leg} ({LEG_NAMES[leg]})\nboard {device_path(leg)}", fontsize=10)
    wires = w.legs[leg]
    _box(ax, -14, 0, 58, 100, f"board {leg}\nATmega328P\n(Nano / Uno)", color="#dfeadf", fontsize=7)
    ax.text(-14, 58, "USB: to the hub (5 V, serial)", ha="center", va="bottom", color=_USB, fontsize=8)
    for i, s in enumerate(wires):
        y = 35 - i * 30
        ax.plot([15, 95], [y + 6, y + 6], color=_SIGNAL, linewidth=2)
        ax.plot([80, 95], [y, y], color=_PLUS, linewidth=2)
        ax.plot([80, 95], [y - 6, y - 6], color=_GND, linewidth=2)
        ax.plot([80, 80], [y, -70], color=_PLUS, linewidth=1)
        ax.plot([74, 74], [y - 6, -78], color=_GND, linewidth=1)
        ax.text(17, y + 8, f"D{s.pin}", ha="left", va="bottom", fontsize=9, fontweight="bold")
        _box(ax, 124, y, 58, 22, f"{s.joint} ({s.role})\nSG90", color="#ffffff", fontsize=8)
    ax.plot([15, 74], [-40, -40], color=_GND, linewidth=1.5, linestyle="--")
    ax.text(17, -38, "GND", ha="left", va="bottom", fontsize=9, fontweight="bold")
    ax.plot([60, 150], [-70, -70], color=_PLUS, linewidth=3)
    ax.plot([60, 150], [-78, -78], color=_GND, linewidth=3)
    ax.text(152, -70, "servo +", va="center", color=_PLUS, fontsize=8)
    ax.text(152, -78, "servo GND", va="center", color=_GND, fontsize=8)
    _draw_imu(ax, w, leg)
    ax.set_xlim(-48, 190)
    ax.set_ylim(-128, 70)
    ax.set_aspect("equal")
    ax.axis("off")


def _draw_imu(ax, w: Wiring, leg: str) -> None:
    """The IMU under the board the description puts it on; with no [imu], dashed under the first
    leg's board as the option it is."""
    here = w.imu is not None and w.imu[0] == leg
    if not here and (w.imu is not None or leg != m.LEGS[0]):
        return
    style = "-" if here else "--"
    for k, (chip, board) in enumerate(IMU_WIRES):
        x = -36 + 14 * k
        ax.plot([x, x], [-50, -100], color=_GND if chip == "GND" else _PLUS if chip == "VCC" else _I2C,
                linewidth=1.5, linestyle=style)
        ax.text(x + 1, -75, f"{chip} {board}", rotation=90, ha="left", va="center", fontsize=6)
    title = f"MPU-6050 (GY-521) at 0x{w.imu[1]:02x}" if here else "optional IMU: MPU-6050 (GY-521)\non one board: [imu] in the description"
    _box(ax, 30, -112, 150, 22, title, color="#ffffff" if here else "#f8f8f8", fontsize=7)


def svg_labels(path: str | Path) -> dict[str, list[str]]:
    """The text of an SVG drawn by draw(), by panel ("robot", "power", "leg-fl", ...): what a test
    compares with the description and the firmware."""
    import xml.etree.ElementTree as ET

    ns = "{http://www.w3.org/2000/svg}"
    root = ET.parse(path).getroot()
    out: dict[str, list[str]] = {}
    for g in root.iter(f"{ns}g"):
        gid = g.get("id", "")
        if gid in ("robot", "power") or gid.startswith("leg-"):
            out[gid] = ["".join(t.itertext()) for t in g.iter(f"{ns}text")]
    return out


# --- udev -------------------------------------------------------------------------------------------


def parse_assignments(items: list[str], what: str) -> dict[str, str]:
    """LEG=VALUE items (from --serial) -> {leg: value}, checked."""
    out: dict[str, str] = {}
    for item in items:
        leg, sep, value = item.partition("=")
        leg, value = leg.strip(), value.strip()
        if not sep or leg not in m.LEGS:
            raise HardwareError(f"{what} {item!r}: give LEG=VALUE with LEG one of {', '.join(m.LEGS)}")
        if leg in out:
            raise HardwareError(f"{what}: leg {leg} is given twice")
        out[leg] = value
    return out


def read_serials(path: str | Path) -> dict[str, str]:
    """A TOML file of serial numbers: fl = "A10KZ3" ... (or the same under [serials])."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise HardwareError(f"cannot read {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise HardwareError(f"{path}: not valid TOML: {e}") from None
    data = data.get("serials", data)
    bad = [k for k in data if k not in m.LEGS]
    if bad:
        raise HardwareError(f"{path}: {', '.join(bad)}: not a leg; the keys are the legs {', '.join(m.LEGS)} (fl = \"SERIAL\")")
    if not all(isinstance(v, str) for v in data.values()):
        raise HardwareError(f"{path}: every serial number must be a string (fl = \"A10KZ3\")")
    return dict(data)


def udev_rules(serials: dict[str, str]) -> str:
    """One udev rule per board, matched by its USB serial number, naming it /dev/quadarm-LEG.

    >>> print(udev_rules({"fl": "A10KZ3"}).splitlines()[-1])
    SUBSYSTEM=="tty", ATTRS{serial}=="A10KZ3", SYMLINK+="quadarm-fl", MODE="0660", GROUP="dialout"
    """
    if not serials:
        raise HardwareError("no serial numbers: give --serial fl=SERIAL ... or --serials FILE")
    for leg, serial in serials.items():
        if not _UDEV_VALUE.fullmatch(serial):
            raise HardwareError(f"the serial number of leg {leg}, {serial!r}, is not one udev can match: letters, digits and . _ : + - "
                                "(read it with: udevadm info -q property -n /dev/ttyUSB0 | grep ID_SERIAL_SHORT)")
    dup = {s for s in serials.values() if list(serials.values()).count(s) > 1}
    if dup:
        raise HardwareError(f"two boards have the serial number {', '.join(sorted(dup))}: udev cannot tell them apart "
                            "(docs/hardware.md: boards without a serial number)")
    lines = [f"# {UDEV_RULES_FILE}: the legs' boards by USB serial number (generated by quadarm hardware udev)",
             f"# install: sudo cp THIS_FILE {UDEV_RULES_FILE} && sudo udevadm control --reload && sudo udevadm trigger"]
    if len(serials) == len(m.LEGS):
        lines.append("# then: quadarm walk --mcu " + ",".join(f"{n}={device_path(n)}" for n in m.LEGS))
    lines += [f'SUBSYSTEM=="tty", ATTRS{{serial}}=="{serials[n]}", SYMLINK+="quadarm-{n}", MODE="0660", GROUP="dialout"'
              for n in m.LEGS if n in serials]
    return "\n".join(lines) + "\n"


def serials_from(file: str | None, items: list[str] | None) -> dict[str, str]:
    """The serial numbers of a TOML file, with LEG=SERIAL items (--serial) over them."""
    serials = read_serials(file) if file else {}
    serials.update(parse_assignments(items or [], "--serial"))
    return serials
