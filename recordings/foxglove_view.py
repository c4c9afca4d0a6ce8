"""The live bus in Foxglove (``quadarm view --foxglove``): every quadarm topic as a JSON channel
with its message type's JSON Schema (from `core.messages`, the one definition, named as the
recorder names it), payloads as they were on the bus, and the 3D channels of
`recordings.foxglove_scene`, served by the foxglove-sdk's WebSocket server.

It shows one robot: the session's (`core.bus.NamespacedSession`), whose keys (rex/quadarm/...)
it serves as a robot with no namespace has them (quadarm/...), so the one layout fits any robot.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter

import foxglove
from foxglove.websocket import ServerListener

from core import messages as m
from core.bus import Node
from core.messages import LEGS
from recordings.foxglove_scene import BODY_FRAME, LOG, ROBOT, ROBOT_PERIOD_NS, SCENE, TRANSFORMS, WORLD_FRAME, FoxgloveScene
from recordings.recorder import schema_json, schema_name


def bus_keys() -> list[tuple[str, m.Topic]]:
    """Every concrete key of `core.messages.TOPICS`, a {leg} topic once per leg."""
    out = []
    for t in m.TOPICS:
        out += [(t.of(leg), t) for leg in LEGS] if "{leg}" in t.key else [(t.key, t)]
    return out


class _Subscribed(ServerListener):
    """Tells the view when a client subscribes to the robot's channels."""

    def __init__(self, view: "FoxgloveView"):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        if channel.topic in (ROBOT, TRANSFORMS):
            self.view._robot_due = 0  # the robot at once, not within a second


class FoxgloveView(Node):
    """The live bus in Foxglove: a Foxglove WebSocket server (foxglove-sdk) on ``host:port``
    (port 0: any free one, see `port`) serving every quadarm topic and the 3D channels.

    The zenoh callback only hands the payload to its JSON channel (which drops it when no client
    subscribes) and keeps the latest servo command and targets per key; a thread turns those into
    the 3D channels at most ``scene_hz`` times a second, and only while a client subscribes to
    one of them, so a viewer left running costs the robot next to nothing."""

    def __init__(self, session, robot, host: str = "127.0.0.1", port: int = 8765, key: str = "quadarm/**", scene_hz: float = 30.0):
        if not scene_hz > 0:
            raise ValueError(f"scene_hz must be positive, got {scene_hz}")
        self.scene = FoxgloveScene(robot, scene_period_ns=0)  # the loop below already keeps to scene_hz
        self.context = foxglove.Context()  # this view's own channels, whatever else the process logs
        self.channels = {k: foxglove.Channel(k, message_encoding="json", context=self.context, schema=foxglove.Schema(
            name=schema_name(t.type), encoding="jsonschema", data=schema_json(t.type))) for k, t in bus_keys()}
        self.scene_channels = {topic: foxglove.Channel(topic, message_encoding=s.encoding, schema=s, context=self.context)
                               for topic, s in FoxgloveScene.schemas().items()}
        self.unknown: Counter[str] = Counter()  # keys that are no quadarm topic (not served)
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._events: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._robot_due = 0
        self.host = host
        try:
            self.server = foxglove.start_server(name=f"quadarm {robot.name}", host=host, port=port, context=self.context,
                                                server_listener=_Subscribed(self))
        except RuntimeError as e:  # the SDK's FoxgloveError: the address is taken or not this machine's
            raise ValueError(f"cannot serve Foxglove on {host}:{port}: {e}") from None
        self.port = self.server.port
        super().__init__(session, "viewer")
        self._thread = threading.Thread(target=self._scene_loop, args=(1.0 / scene_hz,), name="foxglove-scene", daemon=True)
        self._thread.start()
        self._subs.append(session.declare_subscriber(self.key(key), self._on_sample))

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _on_sample(self, sample) -> None:
        key, payload, t = self.local_key(str(sample.key_expr)), sample.payload.to_bytes(), time.time_ns()
        ch = self.channels.get(key)
        if ch is None:
            self.unknown[key] += 1
            return
        ch.log(payload, log_time=t)
        if self.scene.wants(key):
            with self._lock:
                if key == m.EVENTS.key:
                    self._events.append((key, payload, t))
                else:
                    self._latest[key] = (payload, t)

    def _scene_loop(self, period: float) -> None:
        channels = self.scene_channels
        while not self._stop.wait(period):
            with self._lock:
                latest, self._latest = self._latest, {}
                events, self._events = self._events, []
            try:
                if not any(ch.has_sinks() for ch in channels.values()):
                    continue
                now = time.time_ns()
                out = []
                if now >= self._robot_due:
                    self._robot_due = now + ROBOT_PERIOD_NS
                    out += self.scene.robot_messages(now)
                out += self.scene.encode(sorted(((k, p, t) for k, (p, t) in latest.items()), key=lambda s: s[2]) + events)
                for topic, data, t in out:
                    channels[topic].log(data, log_time=t)
            except Exception as e:  # the view keeps running: counted, logged, said on quadarm/events
                self.report_error("making the 3D channels for Foxglove", e)

    def close(self) -> None:
        super().close()
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()


# --- the layout ---------------------------------------------------------------------------------

LAYOUT_FILE = "docs/foxglove-layout.json"
JOINT_LABELS = ("t1", "t2", "t3")


def layout() -> dict:
    """The Foxglove layout of docs/foxglove-layout.json (in Foxglove: Layouts, Import from file):
    the robot in 3D following its body, the static stability margin, the body's roll and pitch
    (with an IMU), each leg's joint angles as
    its leg node commanded them, and the events. Live or from a recording alike."""
    def plot(title: str, series: list[tuple[str, str]], **extra) -> dict:
        return {"paths": [{"value": v, "label": label, "enabled": True, "timestampMethod": "receiveTime"} for v, label in series],
                "showLegend": True, "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp",
                "foxglovePanelTitle": title, **extra}

    config = {
        "3D!robot": {
            "foxglovePanelTitle": "robot (planner's odometry frame)",
            "followTf": BODY_FRAME, "followMode": "follow-position",
            "scene": {"transforms": {"showLabel": False, "axisScale": 0.4}},
            "cameraState": {"distance": 0.75, "perspective": True, "phi": 55, "thetaOffset": 35, "target": [0, 0, 0],
                            "targetOffset": [0, 0, 0], "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.005, "far": 100},
            "transforms": {},
            "topics": {ROBOT: {"visible": True}, SCENE: {"visible": True}},
            "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True, "frameId": WORLD_FRAME, "size": 3, "divisions": 30,
                                "lineWidth": 1, "color": "#8d8d8d80", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        },
        # the margin is -1e9 with no foot on the ground: the axis starts low enough for real margins only
        "Plot!margin": plot("static stability margin (mm)", [(f"{m.GAIT_TARGETS.key}.margin_mm", "margin (mm)")], minYValue=-20),
        "Plot!attitude": plot("body attitude (rad, quadarm/attitude)", [(f"{m.ATTITUDE.key}.roll", "roll"),
                                                                         (f"{m.ATTITUDE.key}.pitch", "pitch")]),
        "RosOut!events": {"foxglovePanelTitle": "events (quadarm/events)", "topicToRender": LOG, "searchTerms": [], "minLogLevel": 1},
    }
    for leg in LEGS:
        config[f"Plot!{leg}"] = plot(f"{leg} joint angles (rad)",
                                     [(f"{m.LEG_SERVO.of(leg)}.joint_rad[{i}]", f"{leg} {j}") for i, j in enumerate(JOINT_LABELS)])

    def split(direction: str, first, second, percent: float) -> dict:
        return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}

    legs = split("column", split("row", "Plot!fl", "Plot!fr", 50), split("row", "Plot!rl", "Plot!rr", 50), 50)
    right = split("column", split("row", "Plot!margin", "Plot!attitude", 50), split("column", legs, "RosOut!events", 65), 22)
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": split("row", "3D!robot", right, 55)}


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":  # python -m recordings.foxglove_view: writes docs/foxglove-layout.json again
    from pathlib import Path

    out = Path(__file__).resolve().parents[1] / LAYOUT_FILE
    out.write_text(layout_json())
    print(out)
