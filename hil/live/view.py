"""The live view: a run served to Foxglove while it happens (``hil log --view``, ``hil bench
--view``), through the foxglove-sdk WebSocket server (the only foxglove-sdk import; the optional
extra ``hil[view]``).

What it serves is what the recording's decoded topics hold, so the shipped layout
(recordings/foxglove-layout.json) shows a live run as it shows a recording: ``/can/NAME`` for every
DBC message, its decoded physical values as JSON with the DBC's JSON schema (Foxglove's plot panel
reads each signal as a number), at most ``max_hz`` messages a second per topic (a browser draws
that; the bus carries 5 000 ENVELOPE frames a second). Beside them ``/hil/error/<demodulator>``:
position and velocity error against TRUTH, for estimates whose sample has a TRUTH frame (truth is
never assumed: no TRUTH frames, no error topics).

It binds 127.0.0.1 unless told otherwise. A bench in a private network namespace serves it from
outside: the logger in the namespace writes the view's messages to a Unix socket (a file: it
crosses network namespaces), and the bench outside serves them (:class:`Relay`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
from collections.abc import Iterable

from hil.errors import UsageError
from hil.protocol import counters, wire

EXTRA = "pip install 'hil[view]'"
MAX_HZ = 50.0  # per topic
MAX_LINE_BYTES = 1 << 16  # one relayed message


def _foxglove():
    try:
        import foxglove
    except ImportError:
        raise UsageError(f"--view: expected the live-view extra ({EXTRA}), but foxglove-sdk is not installed") from None
    return foxglove


def require() -> None:
    """The extra is there, or a one-line UsageError naming it."""
    _foxglove()


def error_schema() -> dict:
    return {"type": "object", "title": "estimate error against TRUTH", "properties": {
        "sample_index": {"type": "integer"},
        "position_err_rad": {"type": "number", "description": "estimate - truth, wrapped to (-pi, pi]; unit: rad"},
        "velocity_err_rad_s": {"type": "number", "description": "estimate - truth; unit: rad/s"}}}


class ViewMessages:
    """Frames in, view messages out: ``(topic, schema name, schema, t_ns, message)``. Pure: time
    is the frames' own. ``slots``: the demodulator name of each ESTIMATE_k slot."""

    def __init__(self, slots: list[str], max_hz: float = MAX_HZ):
        self.slots = list(slots)
        self.period_ns = int(1e9 / max_hz)
        self._last: dict[str, int] = {}
        self._truth: dict[int, tuple[float, float]] = {}  # sample index -> (theta, omega), the recent ones
        self._truth_index = -1

    def take(self, frames: Iterable) -> list[tuple]:
        out = []
        for f in frames:
            m = wire.lookup(f.frame_id)
            if m is None or f.extended:
                continue
            name = m.name
            if name == wire.TRUTH:
                self._note_truth(f)
            elif name.startswith("ESTIMATE_"):
                err = self._error(name, f)
                if err is not None:
                    out.append((f"/hil/error/{err[0]}", "hil.view.error", error_schema(), f.t_ns, err[1]))
            if not self._due(name, f.t_ns):
                continue
            d = wire.decode(f.frame_id, f.data)
            if d is not None:
                out.append((f"/can/{name}", f"hil.dbc.{name}", None, f.t_ns, d[1]))
        return out

    def _due(self, topic: str, t_ns: int) -> bool:
        if t_ns - self._last.get(topic, -(1 << 62)) < self.period_ns:
            return False
        self._last[topic] = t_ns
        return True

    def _note_truth(self, f) -> None:
        d = wire.decode(f.frame_id, f.data, scaling=True)
        if d is None:
            return
        v = d[1]
        k = int(v["TruthCounter"])
        for j, (th, om) in enumerate(((v["TruthTheta0"], v["TruthOmega0"]), (v["TruthTheta1"], v["TruthOmega1"]))):
            self._truth[k + j] = (float(th), float(om))
        self._truth_index = max(self._truth_index, k)
        if len(self._truth) > 4096:
            for key in sorted(self._truth)[:2048]:
                del self._truth[key]

    def _error(self, name: str, f):
        """The error of an estimate whose sample has TRUTH, at most max_hz per demodulator (only the
        counter is unpacked until a sample with truth is found: the bus carries every estimate)."""
        slot = int(name.split("_")[1])
        if slot >= len(self.slots) or self._truth_index < 0:
            return None
        try:
            raw = wire.unpack_fast(name, f.data)
        except ValueError:
            return None
        k = counters.nearest(int(raw["EstCounter"]), self._truth_index, 16)
        truth = self._truth.get(k)
        if truth is None or not self._due(f"/hil/error/{self.slots[slot]}", f.t_ns):
            return None
        d = wire.decode(f.frame_id, f.data)
        if d is None:
            return None
        v = d[1]
        d_th = float(v["EstPosition0"]) - truth[0]
        return self.slots[slot], {"sample_index": k, "position_err_rad": math.remainder(d_th, 2 * math.pi),
                                  "velocity_err_rad_s": float(v["EstVelocity0"]) - truth[1]}


class LiveView:
    """The WebSocket server and its channels (one per topic, made when the topic first appears)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "hil"):
        fg = _foxglove()
        self._fg = fg
        self._ctx = fg.Context()
        try:
            self.server = fg.start_server(name=name, host=host, port=port, context=self._ctx)
        except Exception as e:  # noqa: BLE001 - the sdk raises its own error types for a taken or bad address
            raise UsageError(f"--view-port: expected a free port on {host}, but got {port} ({e})") from None
        self.host, self.port = host, self.server.port
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()
        self.published = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, messages: list[tuple]) -> None:
        with self._lock:
            for topic, schema_name, schema, t_ns, msg in messages:
                ch = self._channels.get(topic)
                if ch is None:
                    if schema is None:
                        schema = wire.json_schema(schema_name.removeprefix("hil.dbc."))
                    ch = self._channels[topic] = self._fg.Channel(
                        topic, schema=self._fg.Schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()),
                        message_encoding="json", context=self._ctx)
                ch.log(msg, log_time=t_ns)
                self.published += 1

    def close(self) -> None:
        self.server.stop()


class ViewSink:
    """What the logger feeds: frames to messages, messages to a LiveView or to a relay socket."""

    def __init__(self, messages: ViewMessages, target):
        self.messages, self.target = messages, target

    def publish(self, frames) -> None:
        msgs = self.messages.take(frames)
        if msgs:
            self.target.publish(msgs)

    def close(self) -> None:
        self.target.close()


class RelayClient:
    """The namespace side of the relay: view messages as JSON lines on a Unix socket."""

    def __init__(self, path: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self.sock.connect(path)
        except OSError as e:
            raise UsageError(f"--view-relay: expected a listening Unix socket, but got {path!r} ({e.strerror})") from None
        self.dropped = 0

    def publish(self, messages: list[tuple]) -> None:
        data = b"".join(json.dumps([t, sn, s, ts, m]).encode() + b"\n" for t, sn, s, ts, m in messages)
        try:
            self.sock.sendall(data)
        except OSError:  # the bench outside went away: the run and its recording go on
            self.dropped += len(messages)

    def close(self) -> None:
        self.sock.close()


class Relay:
    """The outside end: a Unix socket in ``directory`` whose lines go to ``view`` (a thread)."""

    def __init__(self, view: LiveView, directory: str):
        self.view = view
        self.path = os.path.join(directory, "view.sock")
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(self.path)
        self.server.listen(4)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, name="hil-view-relay", daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.server.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except (TimeoutError, OSError):
                continue
            threading.Thread(target=self._read, args=(conn,), daemon=True).start()

    def _read(self, conn) -> None:
        buf = b""
        with conn:
            while not self._stop.is_set():
                chunk = conn.recv(1 << 16)
                if not chunk:
                    return
                buf += chunk
                *lines, buf = buf.split(b"\n")
                if len(buf) > MAX_LINE_BYTES:  # not a line of ours: drop it rather than grow
                    buf = b""
                msgs = []
                for line in lines:
                    try:
                        t, sn, s, ts, m = json.loads(line)
                    except (ValueError, TypeError):
                        continue
                    if isinstance(t, str) and isinstance(sn, str) and isinstance(ts, int) and isinstance(m, dict):
                        msgs.append((t, sn, s if isinstance(s, dict) else None, ts, m))
                if msgs:
                    self.view.publish(msgs)

    def close(self) -> None:
        self._stop.set()
        self.server.close()
        self.thread.join(2)
