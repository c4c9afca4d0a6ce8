"""A stand-in for a leg's microcontroller on a TCP socket (``socket://127.0.0.1:PORT``), for
the bridge tests that need no simulator: it answers the leg protocol the way PROTOCOL.md says
(refused commands keep the old pulses, limits from CONFIGURE), and it can be told to fall
silent, speak another protocol version or drop the connection. The real firmware is tested
in the simulator (tests/test_bridge_sim.py)."""

from __future__ import annotations

import socket
import threading
import time

from bridge import protocol as p


class FakeLeg:
    def __init__(self, protocol: int = p.PROTOCOL_VERSION, pins=(5, 6, 3), port: int = 0):
        self.protocol = protocol
        self.pins = pins
        self.mute = False  # read everything, answer nothing
        self.configure_error = 0  # the last_error it answers CONFIGURE with (0: accepted)
        self.delay_next_s = 0.0  # answer the next frame this late (a loaded line or host), the rest in order after it
        self.received: list[p.Frame] = []
        self.configs: list[p.Configure] = []
        self.pulses = (0, 0, 0)
        self.limits = ((400,) * 3, (2600,) * 3)
        self.configured = False
        self.rejected = 0
        self.connections = 0
        self.t0 = time.monotonic()
        self._srv = socket.create_server(("127.0.0.1", port))
        self.port = self._srv.getsockname()[1]
        self._conn: socket.socket | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def drop(self) -> None:
        """The cable is pulled: the connection closes (the listener stays)."""
        c = self._conn
        if c is not None:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def reset(self) -> None:
        """A power cycle: configuration and pulses are gone."""
        self.configured, self.pulses, self.limits = False, (0, 0, 0), ((400,) * 3, (2600,) * 3)

    def close(self) -> None:
        self._stop.set()
        self.drop()
        self._srv.close()
        self._thread.join(timeout=2)

    def _serve(self) -> None:
        self._srv.settimeout(0.1)
        while not self._stop.is_set():
            try:
                conn, _ = self._srv.accept()
            except (TimeoutError, OSError):
                continue
            self.connections += 1
            self._conn = conn
            dec = p.Decoder()
            conn.settimeout(0.1)
            with conn:
                while not self._stop.is_set():
                    try:
                        data = conn.recv(4096)
                    except TimeoutError:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    out = b"".join(self._answer(f) for f in dec.feed(data))
                    try:
                        conn.sendall(out)
                    except OSError:
                        break
            self._conn = None

    def _status(self, seq: int, error: int = 0) -> bytes:
        flags = (p.Flags.DRIVING if any(self.pulses) else 0) | (p.Flags.CONFIGURED if self.configured else 0)
        return p.encode(p.Status(self.pulses, int(flags), error, 0, 0, 0, self.rejected, self._uptime()), seq)

    def _uptime(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def _answer(self, f: p.Frame) -> bytes:
        self.received.append(f)
        if self.mute:
            return b""
        if self.delay_next_s:
            time.sleep(self.delay_next_s)
            self.configure_error = 0  # the last_error it answers CONFIGURE with (0: accepted)
        self.delay_next_s = 0.0
        msg = f.message
        if isinstance(msg, p.Hello):
            return p.encode(p.HelloReply(self.protocol, 1, 0, 0, 3, tuple(self.pins), 16), f.seq)
        if isinstance(msg, p.Ping):
            return p.encode(p.Pong(self._uptime()), f.seq)
        if isinstance(msg, p.Configure):
            if self.configure_error:
                return self._status(f.seq, self.configure_error)
            self.configs.append(msg)
            self.limits, self.configured = (msg.min_us, msg.max_us), True
            return self._status(f.seq)
        if isinstance(msg, p.SetPulses):
            lo, hi = self.limits
            if not all(a <= v <= b for v, a, b in zip(msg.pulse_us, lo, hi)):
                self.rejected += 1
                return self._status(f.seq, p.LastError.OUT_OF_LIMITS)
            self.pulses = msg.pulse_us
            return self._status(f.seq)
        if isinstance(msg, p.Relax):
            self.pulses = (0, 0, 0)
        return self._status(f.seq)
