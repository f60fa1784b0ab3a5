"""Run nodes against the clock: one node on its own bus (one OS process per node), or several
nodes in one process on a shared python-can virtual bus (tests, and where there is no SocketCAN).

The loop: wait for frames until the node's next deadline (a ``paced`` node: sleep until it, then
take what is queued), hand them to ``update(now_ns, frames)`` with the monotonic clock, send what
it returns, then ``after_send(monotonic_ns, wall_ns)``.
Ctrl-C / SIGTERM ends the loop; the node's final HEARTBEAT/STATUS is sent. While a loop runs, the
two signals only set a flag (:class:`StopRequest`) that the loop reads between iterations: an
exception raised wherever the signal lands could surface inside a C call (the board firmware's
ctypes calls: ``ctypes.ArgumentError``) instead of as KeyboardInterrupt, and lose the report.
A node's report also says how many frames its receive buffer dropped (``rx_dropped``: the kernel's
count for its sockets, SocketCAN and udp_multicast; also live, in STATUS page RXQ and HbFaults
RX_OVERFLOW) and, with ``--reconnect``, how often and how long the bus was down.

Waiting: a ``paced`` node sleeps to its next wake-up; one with ``spin_ns`` > 0 (the simulator,
whose frames are due at exact times) sleeps to ``spin_ns`` before it and spins the rest, so a
late wake-up (~40 us at the median on this machine, more under load) does not make every frame
late. The loop runs with a timer slack of 1 us (Linux ``PR_SET_TIMERSLACK``; the default 50 us
lets the kernel wake a sleeper up to 50 us late to batch wake-ups).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import signal
import threading
import time

from hil.bus import reconnect
from hil.bus.interface import BusLike
from hil.live.node import NodeLike

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.05  # never block longer than this (status frames, stop requests)
TIMER_SLACK_NS = 1_000  # how late the kernel may wake this process's sleeps (Linux default 50 us)
MAX_SPIN_NS = 200_000  # a node's spin_ns is capped here: spinning is CPU the other nodes need
_PR_SET_TIMERSLACK = 29  # linux/prctl.h


DRAIN_ON_STOP_S = 30.0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopRequest:
    """Counts SIGINT / SIGTERM / SIGHUP while a loop runs (the handler does nothing else)."""

    def __init__(self):
        self.count = 0

    def __call__(self, signum, frame) -> None:
        self.count += 1


@contextlib.contextmanager
def stop_on_signals():
    """SIGINT, SIGTERM and SIGHUP set a :class:`StopRequest` for the duration (main thread only: elsewhere
    signals cannot be caught, and the request never fires); the previous handlers come back after."""
    req = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield req
        return
    old = {s: signal.signal(s, req) for s in STOP_SIGNALS}
    try:
        yield req
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _drain_queued(node, bus, stop: StopRequest) -> None:
    """Hand the node what is already queued on the bus (a stopped logger records what arrived
    before the stop), for at most DRAIN_ON_STOP_S; a second Ctrl-C ends it."""
    end = time.monotonic() + DRAIN_ON_STOP_S
    node.quiet = True  # nothing is sent while stopping
    try:
        while time.monotonic() < end and stop.count < 2:
            frames = bus.drain(0.0, 4096)
            if not frames:
                break
            node.update(time.monotonic_ns(), frames)
    finally:
        node.quiet = False


def realtime(priority: int) -> int:
    """Run this process under SCHED_FIFO at ``priority`` (1-99; 0: leave it alone), as a real-time
    node on a HIL rig does (openpilot's realtime processes too). Returns the priority granted: 0
    where the kernel refuses (no CAP_SYS_NICE), with a one-line warning; the node runs on at normal
    priority. Call it after start-up work: a FIFO task computing for seconds would hold a CPU."""
    if priority <= 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError, AttributeError) as e:
        log.warning("real-time priority %d refused (%s): running at normal priority", priority, e)
        return 0
    return int(priority)


def timer_slack(slack_ns: int = TIMER_SLACK_NS) -> bool:
    """Let the kernel wake this thread's sleeps at most ``slack_ns`` late (Linux; True when set).
    Elsewhere, or where the C library cannot be reached, nothing changes."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, int(slack_ns), 0, 0, 0) == 0
    except (OSError, AttributeError, TypeError):
        return False


def wait_until(deadline_ns: int, spin_ns: int, clock=time.monotonic_ns, sleep=time.sleep) -> None:
    """Sleep to ``spin_ns`` before the monotonic ``deadline_ns``, then spin to it (returns at
    once when it has passed)."""
    left = deadline_ns - clock()
    if left > spin_ns:
        sleep((left - spin_ns) * 1e-9)
    while clock() < deadline_ns:
        pass


def run_node(node: NodeLike, bus: BusLike, stop_after_s: float | None = None, cpu_clock=time.process_time, rt_priority: int = 0,
             stop: StopRequest | None = None) -> dict:
    """Run one node until it finishes, ``stop_after_s`` passes, or SIGINT / SIGTERM.
    Returns the node's report plus CPU time and wall time of the loop. ``rt_priority`` > 0: the
    loop runs under SCHED_FIFO (:func:`realtime`). ``stop``: the request of a caller that holds
    the signals itself (:func:`stop_on_signals`) for longer than the loop (a command writing its
    report); else the loop holds them while it runs."""
    if stop is None:
        with stop_on_signals() as stop:
            return run_node(node, bus, stop_after_s, cpu_clock, rt_priority, stop)
    # What was allocated up to here (imports, numba, scipy, cantools, the node) is never garbage:
    # keep the collector from walking it. A full collection of that heap took up to 68 ms here,
    # a stall the latency figures show (openpilot's realtime processes go further, gc.disable()).
    gc.collect()
    gc.freeze()
    granted = realtime(rt_priority)
    timer_slack()
    spin_ns = min(max(int(getattr(node, "spin_ns", 0) or 0), 0), MAX_SPIN_NS)
    t0, c0 = time.monotonic_ns(), cpu_clock()
    deadline = t0 + int(stop_after_s * 1e9) if stop_after_s else None
    seen = stop.count  # a stop requested before the loop (during start-up) still counts
    try:
        while not node.finished and not stop.count:
            now = time.monotonic_ns()
            if deadline is not None and now >= deadline:
                break
            wake = node.next_wakeup_ns()
            wait_s = min(max((wake - now) * 1e-9, 0.0), MAX_WAIT_S)
            if wait_s > 0 and node.paced:  # wake on the schedule, not on every frame heard
                if spin_ns and wait_s < MAX_WAIT_S:
                    wait_until(wake, spin_ns)
                else:
                    time.sleep(wait_s)
                wait_s = 0.0
            frames = bus.drain(wait_s)
            now = time.monotonic_ns()
            if node.next_status_ns is not None and now >= node.next_status_ns:
                node.rx_dropped = bus.rx_dropped()  # read once per STATUS period, for its RXQ page
            out = node.update(now, frames)
            if out:
                bus.send_many(out)
            node.after_send(time.monotonic_ns(), time.time_ns())
    except KeyboardInterrupt:  # raised by a handler of the caller's (outside stop_on_signals)
        stop.count += 1
    interrupted = stop.count > 0 or seen > 0
    if interrupted and node.drain_on_stop:
        _drain_queued(node, bus, stop)
    try:
        node.rx_dropped = bus.rx_dropped()
        bus.send_many(node.final_status(time.monotonic_ns()))
        node.after_send(time.monotonic_ns(), time.time_ns())
    except Exception as e:  # the bus may already be gone; the report still matters
        log.warning("%s: final status not sent: %s", node.node, e)
    wall = (time.monotonic_ns() - t0) * 1e-9
    cpu = cpu_clock() - c0
    r = node.report()
    r.update({"wall_s": wall, "cpu_s": cpu, "cpu_fraction": cpu / wall if wall > 0 else 0.0, "interrupted": interrupted,
              "send_errors": bus.send_errors, "rt_priority": granted})
    _bus_faults(r, bus)
    return r


def _bus_faults(report: dict, bus) -> None:
    """Receive-buffer overflow (where the backend exposes it) and outages survived, in the report."""
    dropped = bus.rx_dropped()
    if dropped is not None:
        report["rx_dropped"] = dropped
        if dropped:
            log.warning("receive buffer overflowed: %d frames dropped by the kernel", dropped)
    if isinstance(bus, reconnect.ReconnectingBus):
        report["bus_outages"] = bus.status()


def run_together(pairs: list[tuple[NodeLike, BusLike]], stop_after_s: float | None = None, until=None) -> list[dict]:
    """Run several (node, bus) pairs round-robin in this process, until ``until(nodes)`` is true
    (default: the first node has finished), ``stop_after_s``, SIGINT / SIGTERM / SIGHUP or
    KeyboardInterrupt. The signals only set a flag the loop reads between rounds, as in
    :func:`run_node`: raised inside python-can's virtual bus (a ``queue.Queue``), an exception can
    leave the queue's lock held, and the final sends then wait on it forever."""
    with stop_on_signals() as stop:
        return _run_together(pairs, stop_after_s, until, stop)


def _run_together(pairs, stop_after_s, until, stop: StopRequest) -> list[dict]:
    nodes = [n for n, _ in pairs]
    until = until or (lambda ns: ns[0].finished)
    t0, c0 = time.monotonic_ns(), time.process_time()
    deadline = t0 + int(stop_after_s * 1e9) if stop_after_s else None
    interrupted = False
    try:
        while not until(nodes) and not stop.count:
            now = time.monotonic_ns()
            if deadline is not None and now >= deadline:
                break
            wake = min(n.next_wakeup_ns() for n in nodes)
            wait_s = min(max((wake - now) * 1e-9, 0.0), 0.002)
            for i, (node, bus) in enumerate(pairs):
                frames = bus.drain(wait_s if i == 0 else 0.0)
                out = node.update(time.monotonic_ns(), frames)
                if out:
                    bus.send_many(out)
                node.after_send(time.monotonic_ns(), time.time_ns())
    except KeyboardInterrupt:
        interrupted = True
    interrupted = interrupted or stop.count > 0
    try:
        for node, bus in pairs:  # every node's last HEARTBEAT/STATUS, then let the others read what is queued
            bus.send_many(node.final_status(time.monotonic_ns()))
            node.after_send(time.monotonic_ns(), time.time_ns())
        for _ in range(3):
            for node, bus in pairs:
                frames = bus.drain(0.005)
                out = node.update(time.monotonic_ns(), frames) if frames else []
                bus.send_many(out)
                node.after_send(time.monotonic_ns(), time.time_ns())
    except KeyboardInterrupt:
        interrupted = True
    wall = (time.monotonic_ns() - t0) * 1e-9
    cpu = time.process_time() - c0
    reports = []
    for node, bus in pairs:
        r = node.report()
        r.update({"wall_s": wall, "cpu_s": cpu, "cpu_fraction": cpu / wall if wall > 0 else 0.0, "interrupted": interrupted,
                  "cpu_note": "one process runs every node: cpu is the whole process", "send_errors": bus.send_errors})
        reports.append(r)
    return reports
