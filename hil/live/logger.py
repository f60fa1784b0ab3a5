"""``LoggerNode``: every frame on the bus into an MCAP :class:`hil.recording.mcap_io.Recorder`; its own
HEARTBEAT/STATUS frames are recorded too (directly when the bus does not echo them back)."""

from __future__ import annotations

from typing import Protocol

from hil.bus.interface import Frame
from hil.live.node import Node


class FrameSink(Protocol):
    """Where the logger also shows what it records (the live view, :class:`hil.live.view.ViewSink`)."""

    def publish(self, frames) -> None: ...


class LoggerNode(Node):
    node = "LOGGER"
    drain_on_stop = True  # on Ctrl-C / SIGTERM, record what is already queued before closing

    def __init__(self, recorder, records_own: bool = True, fd: bool = True, poll_period_ns: int = 0, view: FrameSink | None = None):
        super().__init__(fd, poll_period_ns)
        self.recorder = recorder
        self.view = view
        self.records_own = records_own
        self.state = "RUNNING"
        self.received = 0
        self.counts: dict[int, int] = {}
        self._own: list = []
        self.t_first_ns: int | None = None  # receive times of the first and last frame recorded: a restart's
        self.t_last_ns: int | None = None   # gap is the time between one instance's last and the next one's first

    def update(self, now_ns: int, frames: list) -> list:
        self.recorder.write_batch(frames)
        if self.view is not None:
            self.view.publish(frames)
        if frames:
            if self.t_first_ns is None:
                self.t_first_ns = frames[0].t_ns
            self.t_last_ns = frames[-1].t_ns
        for f in frames:
            self.counts[f.frame_id] = self.counts.get(f.frame_id, 0) + 1
        self.received += len(frames)
        self.advance_poll(now_ns)
        out = self.housekeeping(now_ns)
        if self.records_own:
            self._own = out
        return out

    def final_status(self, now_ns: int) -> list:
        out = super().final_status(now_ns)
        if self.records_own:
            self._own = out
        return out

    def after_send(self, now_ns: int, wall_ns: int) -> None:
        own = [Frame(fid, data, fd, wall_ns) for fid, data, fd in self._own]
        self.recorder.write_batch(own)
        if self.view is not None and own:
            self.view.publish(own)
        self._own = []

    def status_values(self) -> dict:
        return {"StFramesReceived": self.received, "StUnknownFrames": self.recorder.unknown}

    def report(self) -> dict:
        return {"node": self.node, "frames_received": self.received, "frames_recorded": self.recorder.frames,
                "unknown_frames": self.recorder.unknown, "by_id": {f"0x{k:03x}": v for k, v in sorted(self.counts.items())},
                "path": str(self.recorder.path), "t_first_ns": self.t_first_ns, "t_last_ns": self.t_last_ns}
