"""The live bench: logger, demodulator and simulator as separate OS processes on one bus (or, where
there is no bus to share, as nodes in this process on python-can's virtual bus), one run of a
scenario, then the comparison with the offline path.

Process mode: start ``hil log``, ``hil demod``, ``hil sim --wait-start`` in any order; wait for the
three HEARTBEATs; send CONTROL START; wait for the simulator to finish and the demodulator to have
seen every frame; stop the demodulator, then the logger, with SIGTERM (each by its pid); read their
reports. Every child is killed in the ``finally`` if it is still there.

Then the comparison of the live run with the offline path (:mod:`hil.live.compare`); CPU and
latency figures come from :mod:`hil.live.accounting`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil import scenario
from hil.bus import config, pair, sockets
from hil.errors import HilError, UsageError
from hil.live import accounting, compare
from hil.live.control import Controller, RealClock, heartbeat_of
from hil.live.runner import stop_on_signals
from hil.protocol import wire
from hil.recording import mcap_io
from hil.recording.session import recorder_for, recording_name
from hil.scenario import faults

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 60.0  # imports and numba compilation of three processes on a slow machine
DRAIN_TIMEOUT_S = 3.0  # no progress for this long: the demodulator has seen all it will see
DRAIN_MAX_S = 120.0
STOP_TIMEOUT_S = 20.0
#: the demodulator's loop runs under SCHED_FIFO at this priority where allowed (root: --netns
#: always is): it is the node whose latency is measured (figures: docs/live-bench.md); refused, it
#: warns and runs at normal priority
DEMOD_RT_PRIORITY = 10
#: the simulator's loop likewise, just below the demodulator: at normal priority a third of its
#: frames left more than a period late (pacing p99 2.2-2.7 ms, 20 s runs at 10 kHz), waiting for
#: the other processes' time slices; at 9, 1-2 % (p99 0.3-0.5 ms; 0.15-0.19 ms since its STATUS
#: pages cost less). It sleeps between frames (no spin), so it takes little of the CPU it may
#: preempt for (docs/live-bench.md)
SIM_RT_PRIORITY = 9
WATCH_TICK_S = 0.02  # how often the bench reads its own socket (HEARTBEAT/STATUS) during a run
#: what the bench reads on the bus: the nodes' HEARTBEAT and STATUS. Decoding every ENVELOPE,
#: ESTIMATE and TRUTH frame as well took a fifth of a core during a 10 kHz run, beside the nodes
_STATUS_IDS = {wire.frame_id(wire.status_name(n)): n for n in wire.NODE_IDS}
WATCHED_IDS = sorted([wire.frame_id(wire.heartbeat_name(n)) for n in wire.NODE_IDS] + list(_STATUS_IDS))
MAX_RESTARTS = 3  # per node, with --restart
RESTARTABLE = ("demod", "log")  # the simulator owns the run's timeline: it dying ends the run
#: the logger runs this much nicer than the other nodes: it is the one node nothing waits on (its
#: frames carry their receive time, its buffers hold seconds), and a logger tick of ~200 frames
#: must not hold up the demodulator's wake-up (docs/live-bench.md). Only where its receive buffer
#: can be forced to hold seconds (root): otherwise net.core.rmem_max caps it at a fraction of a
#: second of the bus, and a niced logger on a busy machine overflowed it (2461 frames lost in a
#: 1 s bench as uid 65534 beside another job's two busy processes)
LOGGER_NICE_STEP = 10


class BenchError(HilError):
    exit_code = 1


@dataclass
class BenchOptions:
    scenario: str = "bench-default"
    overrides: list = field(default_factory=list)
    bus: config.BusConfig | None = None  # None: in-process virtual bus
    out_dir: Path = Path("recordings")
    truth_every: int = 10
    estimate_every: int = 1
    verify_wire: bool = True
    python: str = sys.executable
    ready_timeout_s: float = READY_TIMEOUT_S
    nice: int = 0  # niceness of the node processes (negative: ahead of other work; needs root)
    pin: bool = False  # demodulator alone on the last CPU, the other nodes on the rest
    demod_poll_us: float | None = None  # the demodulator's tick (None: hil demod's default)
    demod_rt_priority: int = DEMOD_RT_PRIORITY  # SCHED_FIFO priority of the demodulator's loop (0: normal)
    sim_rt_priority: int = SIM_RT_PRIORITY  # SCHED_FIFO priority of the simulator's loop (0: normal)
    restart: bool = False  # a demodulator or logger that dies mid-run is started again (else the run fails)
    source: str = "sim"  # the sample source: "sim" (started here, with truth) or "board" (on the bus already, found by its heartbeat)
    commanded_rad_s: float | None = None  # with an external source: the speed the motor was commanded to (Table 4)
    view: object | None = None  # in one process: the live view the logger feeds (hil.live.logger.FrameSink)
    view_relay: str | None = None  # as processes: the Unix socket the logger sends the live view to (served by the caller)


def load_bench_scenario(name: str, overrides: list) -> tuple[scenario.Scenario, list, str]:
    """The scenario with the ADC switched on if needed (the wire carries ADC codes); returns the
    scenario, the overrides actually used and a note ('' when nothing was changed)."""
    scn = scenario.load(name, overrides)
    note = ""
    if not scn.resolver.adc.enabled:
        overrides = list(overrides) + ["resolver.adc.enabled=true"]
        scn = scenario.load(name, overrides)
        note = "resolver.adc.enabled set to true: the ENVELOPE frame carries 12-bit ADC codes"
    if scn.n_samples % wire.SAMPLES_PER_ENVELOPE:
        raise UsageError(f"scenario.duration_s: expected a whole number of ENVELOPE frames ({wire.SAMPLES_PER_ENVELOPE} samples each), "
                         f"but got {scn.n_samples} samples")
    return scn, overrides, note


# --- process mode -------------------------------------------------------------------------------

def _bus_args(cfg: config.BusConfig) -> list[str]:
    a = ["-i", cfg.interface, "-c", cfg.channel, "--fd" if cfg.fd else "--no-fd"]
    if cfg.bitrate:
        a += ["-b", str(cfg.bitrate)]
    if cfg.data_bitrate:
        a += ["--data-bitrate", str(cfg.data_bitrate)]
    if cfg.internal_channel:
        a += ["--internal-channel", cfg.internal_channel]
    return a


class _Children:
    """Child processes started by the bench, stopped and reaped whatever happens."""

    def __init__(self, nice: int = 0, pin: bool = False, restart: bool = False):
        self.nice = nice
        self.logger_nicer = sockets.receive_buffer_forced()
        if not self.logger_nicer:
            log.info("the logger runs as nice as the other nodes: without root its receive buffer is capped by net.core.rmem_max")
        self.restart = restart
        self.cmds: dict[str, list[str]] = {}
        self.restarts: dict[str, int] = {}
        self.restarted_at: dict[str, float] = {}  # monotonic time of each node's last restart
        self.events: list[dict] = []  # what happened to the nodes: restarts by the bench, restarts seen on the bus
        self.t_start: float | None = None  # monotonic time of START
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.cpus = {"demod": {cpus[-1]}, "other": set(cpus[:-1])} if pin and len(cpus) >= 2 else None
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.outputs: dict[str, list[Path]] = {}  # every instance's stdout/stderr file, in start order

    def start(self, name: str, cmd: list[str], log_path: Path) -> subprocess.Popen:
        # the first instance's command and log name: a restart's are derived from them
        self.logs.setdefault(name, log_path)
        self.cmds.setdefault(name, cmd)
        self.outputs.setdefault(name, []).append(log_path)
        with open(log_path, "wb") as out:
            nice = self.nice_of(name)
            cpus = (self.cpus["demod"] if name == "demod" else self.cpus["other"]) if self.cpus else None

            def setup():
                if nice:
                    os.nice(nice)
                if cpus:
                    os.sched_setaffinity(0, cpus)

            p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 preexec_fn=setup if (nice or cpus) else None)
        self.procs[name] = p
        log.info("started %s pid %d: %s", name, p.pid, " ".join(cmd))
        return p

    def nice_of(self, name: str) -> int:
        return self.nice + (LOGGER_NICE_STEP if name == "log" and self.logger_nicer else 0)

    def at_s(self) -> float | None:
        return None if self.t_start is None else round(time.monotonic() - self.t_start, 3)

    def try_restart(self, name: str) -> bool:
        """Start ``name`` again after it died (``--restart``); False when it may not be."""
        rc = self.procs[name].returncode
        if not self.restart or name not in RESTARTABLE or self.restarts.get(name, 0) >= MAX_RESTARTS:
            return False
        n = self.restarts[name] = self.restarts.get(name, 0) + 1
        log_path = self.logs[name].with_name(f"{self.logs[name].stem}-{n}.out")
        cmd = list(self.cmds[name])
        # each logger instance writes its own file and report: the one it replaces may be half
        # written (SIGKILL), and the bench accounts for every file and the gap between them
        if name == "log":
            for flag in ("-o", "--report"):
                k = cmd.index(flag) + 1
                first = Path(self.cmds[name][k])
                cmd[k] = str(first.with_name(f"{first.stem}-{n}{first.suffix}"))
        p = self.start(name, cmd, log_path)
        self.restarted_at[name] = time.monotonic()
        self.events.append({"event": "restarted by the bench", "node": name, "exit_code": rc, "at_s": self.at_s(), "new_pid": p.pid})
        log.warning("%s exited with code %s mid-run; started again (pid %d)", name, rc, p.pid)
        return True

    def tail(self, name: str, n: int = 5) -> str:
        try:
            return " | ".join(self.outputs[name][-1].read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return ""

    def stop(self, name: str, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        p = self.procs.get(name)
        if p is None:
            return None
        if p.poll() is None:
            # SIGTERM, not SIGINT: a process started from a non-interactive shell's background job
            # inherits SIGINT ignored, SIGTERM is always handled (hil.cli.main)
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) did not stop on SIGTERM; SIGKILL", name, p.pid)
                p.kill()
                p.wait()
        return p.returncode

    def kill_all(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Stop every child still running and wait for it: SIGTERM to the sample source and the
        demodulator first, then to the logger (it records what they sent last and finishes the
        file), SIGKILL only to what is still there after ``timeout_s``. Signals to the bench itself
        meanwhile are counted, not raised: the cleanup is not cut short (hil.live.runner)."""
        with stop_on_signals():
            for group in ([n for n in self.procs if n != "log"], ["log"]):
                live = [self.procs[n] for n in group if n in self.procs and self.procs[n].poll() is None]
                for p in live:
                    p.terminate()
                end = time.monotonic() + timeout_s
                for p in live:
                    try:
                        p.wait(max(end - time.monotonic(), 0.1))
                    except subprocess.TimeoutExpired:
                        log.warning("pid %d did not stop on SIGTERM within %g s; SIGKILL", p.pid, timeout_s)
                        p.kill()
                        p.wait()


def _watch(bus, until, timeout_s: float, children: _Children, status: dict) -> bool:
    """Read HEARTBEAT/STATUS frames into ``status`` until ``until(status)`` or the timeout; a child
    that died is an error."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        # a tick, not a wake-up per frame: where the ids cannot be filtered in the kernel this
        # socket hears every ENVELOPE frame too, and each wake-up costs the CPU the nodes need
        time.sleep(WATCH_TICK_S)
        for f in bus.drain(0.0, 4096):
            hb = heartbeat_of(f)
            if hb is not None:
                node = status.setdefault(hb.node, {})
                if "HbUptime" in node and hb.uptime_s + 0.5 < node["HbUptime"]:  # the node started again
                    children.events.append({"event": "restart seen on the bus (heartbeat uptime fell)", "node": hb.node,
                                            "uptime_before_s": node["HbUptime"], "uptime_after_s": hb.uptime_s,
                                            "at_s": children.at_s()})
                node.update(HbUptime=hb.uptime_s, HbCtlSeq=hb.ctl_seq, HbFaults=hb.faults, state=hb.state, heard_at=time.monotonic())
            elif f.frame_id in _STATUS_IDS:
                _, v = wire.decode(f.frame_id, f.data)
                status.setdefault(_STATUS_IDS[f.frame_id], {}).update(v)
        if until(status):
            return True
        for name, p in list(children.procs.items()):
            if p.poll() is not None and p.returncode != 0 and not children.try_restart(name):
                raise BenchError(f"{name}: expected it to run, but it exited with code {p.returncode}: {children.tail(name)}")
    return until(status)


#: the node each restartable child is on the bus
NODE_OF = {"demod": "DEMOD", "log": "LOGGER"}


def _await_restarted(bus, children: _Children, status: dict, timeout_s: float) -> None:
    """Wait until every node the bench restarted has been heard since (its heartbeat): a node
    still starting up (python, its imports) has no signal handler yet, and a SIGTERM then would
    kill it with neither its file finished nor its report written."""
    def new(node: dict, t: float) -> bool:
        # heard since the restart, and young enough to be the new instance (a heartbeat the old
        # one sent before it died can still be queued in the socket)
        heard = node.get("heard_at", 0.0)
        return heard > t and node.get("HbUptime", math.inf) <= heard - t + 1.0

    def ready(s) -> bool:
        return all(new(s.get(NODE_OF[n], {}), t) for n, t in children.restarted_at.items())
    if children.restarted_at and not _watch(bus, ready, timeout_s, children, status):
        late = [n for n, t in children.restarted_at.items() if not new(status.get(NODE_OF[n], {}), t)]
        raise BenchError(f"{', '.join(late)}: expected a HEARTBEAT within {timeout_s:g} s of the restart, but heard none")


def _settle(bus, node: str, signal_name: str, children, status: dict, idle_per_s: float = 1000.0,
            max_s: float = DRAIN_MAX_S) -> None:
    """Wait until ``node``'s STATUS counter ``signal_name`` grows by less than ``idle_per_s`` in a
    second (only the heartbeats are left: it has caught up)."""
    t0 = time.monotonic()
    last = None
    while time.monotonic() - t0 < max_s:
        _watch(bus, lambda s: False, 1.0, children, status)
        v = status.get(node, {}).get(signal_name)
        if v is not None and last is not None and v - last < idle_per_s:
            return
        last = v


def run_processes(opts: BenchOptions, scn, overrides: list, rec_path: Path) -> dict:
    cfg = opts.bus
    scn_path = str(scenario.resolve_path(opts.scenario).resolve())
    sets = [x for o in overrides for x in ("--set", o)]
    work = Path(tempfile.mkdtemp(prefix="hil-bench-"))
    board = opts.source == "board"
    source = "BOARD" if board else "SIM"
    r = {n: work / f"{n}.json" for n in (("demod", "log") if board else ("sim", "demod", "log"))}
    dump = work / "demod.npz"
    hil = [opts.python, "-m", "hil"]
    children = _Children(opts.nice, opts.pin, opts.restart)
    status: dict = {}
    cpu0: dict = {}
    timing = {}
    try:
        # the PC nodes' heartbeats are on the internal channel, so it is read too; only what _watch
        # and the Controller read passes, the rest dropped in the kernel where it can be (its own
        # receive drops are not checked: the nodes' are)
        with pair.open_bus(cfg, filters=WATCHED_IDS, receive_internal=True, kernel_filter=True) as bus:
            children.start("log", hil + ["log", "-o", str(rec_path), "--scenario", scn_path, *sets, *_bus_args(cfg),
                                         "--report", str(r["log"]), *(["--view-relay", opts.view_relay] if opts.view_relay else [])],
                           work / "log.out")
            children.start("demod", hil + ["demod", scn_path, *sets, *_bus_args(cfg), "--estimate-every", str(opts.estimate_every),
                                           *([] if opts.demod_poll_us is None else ["--poll-period-us", str(opts.demod_poll_us)]),
                                           "--rt-priority", str(opts.demod_rt_priority),
                                           "--dump", str(dump), "--report", str(r["demod"])], work / "demod.out")
            if not board:
                children.start("sim", hil + ["sim", scn_path, *sets, *_bus_args(cfg), "--wait-start", "--truth-every",
                                             str(opts.truth_every), "--rt-priority", str(opts.sim_rt_priority), "--report", str(r["sim"])],
                               work / "sim.out")
            # an external board is found by its heartbeat; READY or STOPPED (after an earlier run) will take a START
            ready = lambda s: all(s.get(n, {}).get("state") in ("READY", "RUNNING", "STOPPED" if n == "BOARD" else "READY")
                                  for n in (source, "DEMOD", "LOGGER"))
            t = time.monotonic()
            if not _watch(bus, ready, opts.ready_timeout_s, children, status):
                raise BenchError(f"nodes: expected HEARTBEATs from {source}, DEMOD and LOGGER within {opts.ready_timeout_s:g} s, "
                                 f"but got {sorted(status)} on {cfg.describe()}")
            timing["ready_s"] = time.monotonic() - t
            for name, p in children.procs.items():
                cpu0[name] = accounting.proc_cpu_s(p.pid)
            t_start = time.monotonic()
            children.t_start = t_start
            limit = scn.duration_s * 3 + 30
            if board:
                sim_report = _run_external(bus, scn, children, status, limit)
                t_sim_end = time.monotonic()
                cpu1 = {n: accounting.proc_cpu_s(p.pid) for n, p in children.procs.items() if n not in children.restarts}
            else:
                bus.send(wire.frame_id(wire.CONTROL), wire.control_payload("START", "ALL", seq=1), False)
                log.info("START sent")
                sim = children.procs["sim"]
                # keep reading the bus while the run lasts: a socket nobody reads only fills up
                while sim.poll() is None:
                    if time.monotonic() - t_start > limit:
                        raise BenchError(f"sim: expected the run to end within {limit:g} s, but it is still running")
                    _watch(bus, lambda s: False, 0.2, children, status)
                t_sim_end = time.monotonic()
                # CPU over the run only for a process that lived through it (a restarted one did not)
                cpu1 = {n: accounting.proc_cpu_s(p.pid) for n, p in children.procs.items() if n != "sim" and n not in children.restarts}
                if sim.returncode != 0:
                    raise BenchError(f"sim: expected exit code 0, but got {sim.returncode}: {children.tail('sim')}")
                sim_report = json.loads(r["sim"].read_text())
            n_sent = sim_report["frames_sent"]
            seen = lambda s: s.get("DEMOD", {}).get("StFramesReceived", 0) + s.get("DEMOD", {}).get("StFramesLost", 0)
            # wait while the demodulator is still catching up (it reports at 10 Hz), at most DRAIN_MAX_S
            t_drain, last, last_change = time.monotonic(), -1, time.monotonic()
            while time.monotonic() - t_drain < DRAIN_MAX_S:
                if _watch(bus, lambda s: seen(s) >= n_sent, 0.5, children, status):
                    break
                if seen(status) != last:
                    last, last_change = seen(status), time.monotonic()
                elif time.monotonic() - last_change > DRAIN_TIMEOUT_S:
                    break
            timing["drain_s"] = time.monotonic() - t_drain
            _settle(bus, "LOGGER", "StFramesReceived", children, status)
            timing["run_s"] = t_sim_end - t_start
            _await_restarted(bus, children, status, opts.ready_timeout_s)
        # stop the demodulator first (its last STATUS is recorded), then the logger
        rc_demod = children.stop("demod")
        rc_log = children.stop("log")
        if rc_demod != 0 or rc_log != 0:
            raise BenchError(f"demod/log: expected a clean exit on SIGTERM, but got {rc_demod}/{rc_log}: "
                             f"{children.tail('demod')} {children.tail('log')}")
        n_log = children.restarts.get("log", 0)
        if n_log:  # the last logger's report; its predecessors' files are accounted for below
            r["log"] = _restarted(r["log"], n_log)
        reports = {n: json.loads(r[n].read_text()) for n in r} | ({"board": sim_report} if board else {})
        lg = reports["log"]
        lg["files"] = (recording_files([rec_path] + [_restarted(rec_path, k) for k in range(1, n_log + 1)]) if n_log else
                       [{"path": lg["path"], "frames": lg["frames_recorded"], "t_first_ns": lg["t_first_ns"], "t_last_ns": lg["t_last_ns"]}])
        cpu = {} if board else {"sim": sim_report["cpu_s"] / timing["run_s"] if timing["run_s"] else 0.0}
        for n in ("demod", "log"):
            if cpu0.get(n) is not None and cpu1.get(n) is not None:
                cpu[n] = (cpu1[n] - cpu0[n]) / (t_sim_end - t_start)
        with np.load(dump) as z:
            arrays = {k: z[k] for k in z.files}
        lat = arrays.pop("latency_ns", None)
        if lat is not None and lat.size:
            timing["latency_by_second"] = accounting.latency_by_second(lat, wire.SAMPLES_PER_ENVELOPE, scn.sample_rate_hz)
        return {"mode": "processes", "bus": cfg.as_dict(), "reports": reports, "cpu_fraction": cpu, "events": children.events,
                "cpu_basis": ("utime+stime from /proc between START and the board's STOPPED, per wall second" if board else
                              "utime+stime from /proc between START and the simulator's exit, per wall second (sim: its own run loop)"),
                "timing": timing, "dump": arrays}
    finally:
        children.kill_all()
        shutil.rmtree(work, ignore_errors=True)  # what a failure needs to say is in its message (the nodes' last lines)


def _run_external(bus, scn, children: _Children, status: dict, limit_s: float) -> dict:
    """A run of a sample source the bench did not start (a board, real or stand-in): CONFIGURE it
    to the scenario's rate and duration and START every node, each acknowledged in the board's
    heartbeat (:class:`hil.live.control.Controller`), then read the bus until the board reports
    STOPPED (it ends the run after CtlDuration) and STOP it. What stands in for the simulator's
    report: the board's own counts from its STATUS pages."""
    ctl = Controller(bus, RealClock(), "BOARD")
    ctl.find(5.0)
    ctl.command("CONFIGURE", sample_rate_hz=scn.sample_rate_hz, duration_s=scn.duration_s)
    t0 = time.monotonic()
    children.t_start = t0
    ctl.command("START", address="ALL")  # the demodulator starts its run at sample 0 on the same START
    log.info("START acknowledged by the board")
    stopped = lambda s: s.get("BOARD", {}).get("state") == "STOPPED" and s["BOARD"].get("HbCtlSeq") == ctl.seq
    if not _watch(bus, stopped, limit_s, children, status):
        raise BenchError(f"BOARD: expected it to end the {scn.duration_s:g} s run by itself (state STOPPED), "
                         f"but after {limit_s:g} s it says {status.get('BOARD', {}).get('state')}")
    _watch(bus, lambda s: False, 0.3, children, status)  # the STATUS pages sent with that heartbeat, and the last
    board = status.get("BOARD", {})
    return {"node": "BOARD", "frames_sent": int(board.get("StFramesSent", scn.n_samples // wire.SAMPLES_PER_ENVELOPE)),
            "frames_expected": scn.n_samples // wire.SAMPLES_PER_ENVELOPE, "pacing_error": None, "cpu_s": None,
            "run_s": time.monotonic() - t0}


# --- in-process mode ----------------------------------------------------------------------------

def _restarted(path: Path, k: int) -> Path:
    """The file the k-th restarted logger writes in place of ``path`` (see ``_Children.try_restart``)."""
    return path.with_name(f"{path.stem}-{k}{path.suffix}")


def recording_files(paths: list[Path]) -> list[dict]:
    """Each recording file of a run, in order: frames, first and last receive time, and the time
    not recorded since the file before it (a logger restart's gap)."""
    out, last_ns = [], None
    for p in paths:
        if not p.exists():
            out.append({"path": str(p), "frames": 0, "missing": True})
            continue
        fr = mcap_io.read_recording(p).frames
        t = fr.t_ns
        row = {"path": str(p), "frames": len(fr), "t_first_ns": int(t[0]) if len(fr) else None,
               "t_last_ns": int(t[-1]) if len(fr) else None}
        if last_ns is not None and row["t_first_ns"] is not None:
            row["gap_before_s"] = (row["t_first_ns"] - last_ns) / 1e9
        last_ns = row["t_last_ns"] if row["t_last_ns"] is not None else last_ns
        out.append(row)
    return out


def run_in_process(opts: BenchOptions, scn, rec_path: Path, channel: str | None = None) -> dict:
    from hil.live.demodulator import DemodulatorNode
    from hil.live.logger import LoggerNode
    from hil.live.runner import run_together
    from hil.live.simulator import SimulatorNode

    channel = channel or f"hil-bench-{os.getpid()}"
    factory = pair.VirtualBusFactory(channel, fd=True)
    cfg = config.BusConfig("virtual", channel, fd=True, source="in-process")
    sim = SimulatorNode(scn, truth_every=opts.truth_every, autostart=True, fd=True)
    demod = DemodulatorNode(scn, estimate_every=opts.estimate_every, fd=True)
    try:
        with recorder_for(rec_path, cfg, scn) as rec:
            logger = LoggerNode(rec, records_own=True, fd=True, view=opts.view)
            t0 = time.monotonic()
            reports = run_together([(sim, factory()), (demod, factory()), (logger, factory())])
            run_s = time.monotonic() - t0
    finally:
        factory.close_all()
    rs = dict(zip(("sim", "demod", "log"), reports))
    return {"mode": "in-process", "bus": cfg.as_dict(), "reports": rs, "cpu_fraction": {"all": rs["sim"]["cpu_fraction"]},
            "cpu_basis": "one process runs all three nodes", "timing": {"run_s": run_s}, "dump": demod.store.arrays()}


# --- the whole bench ----------------------------------------------------------------------------

def run(opts: BenchOptions) -> dict:
    scn, overrides, note = load_bench_scenario(opts.scenario, opts.overrides)
    if len(scn.demodulators) > wire.MAX_ESTIMATE_SLOTS:
        raise UsageError(f"demodulators: expected at most {wire.MAX_ESTIMATE_SLOTS}, but got {len(scn.demodulators)}")
    if opts.source not in ("sim", "board"):
        raise UsageError(f"source: expected sim or board, but got {opts.source!r}")
    if opts.source == "board" and opts.bus is None:
        raise UsageError("source: expected a bus the board is on (SocketCAN, or udp_multicast in a network namespace) for an "
                         "external source, but got the in-process virtual bus")
    rec_path = Path(opts.out_dir) / recording_name(scn.name)
    t0 = time.time_ns()
    if opts.bus is None:
        res = run_in_process(opts, scn, rec_path)
    else:
        res = run_processes(opts, scn, overrides, rec_path)
    slots = list(scn.demodulators)
    if opts.source == "board":  # no truth: what needs none (Table 4), and live == offline on the received codes
        cmp_ = compare.compare_external(scn, res.pop("dump"), rec_path, slots, opts.verify_wire, opts.commanded_rad_s)
    else:
        cmp_ = compare.compare(scn, res.pop("dump"), rec_path, slots, opts.verify_wire, res["reports"].get("demod"))
    rep = res["reports"]
    d = rep["demod"]
    src = rep["board" if opts.source == "board" else "sim"]
    out = {
        "scenario": scn.name, "sample_rate_hz": scn.sample_rate_hz, "duration_s": scn.duration_s, "note": note,
        "overrides": overrides, "recording": str(rec_path), "started_utc_ns": t0, "slots": slots,
        "recordings": [f["path"] for f in rep["log"].get("files", [])] or [str(rec_path)],
        "mode": res["mode"], "bus": res["bus"],
        "source": opts.source,
        "frames": {"sent": src["frames_sent"], "expected": src["frames_expected"], "received": d["frames_received"],
                   "lost": d["frames_lost"], "duplicated": d["frames_duplicated"], "out_of_order": d["frames_out_of_order"],
                   "corrupt": d["frames_corrupt"], "unconfirmed": d["frames_unconfirmed"],
                   "reordered": d["frames_reordered"],
                   "estimates_sent": d["estimates_sent"],
                   "recorded": sum(f["frames"] for f in rep["log"]["files"]) if "files" in rep["log"] else rep["log"]["frames_recorded"]},
        "latency": d["latency"], "pacing_error": src["pacing_error"],
        "cpu_fraction": res["cpu_fraction"], "cpu_basis": res["cpu_basis"], "timing": res["timing"],
        "comparison": cmp_, "reports": rep, "events": res.get("events", []),
    }
    out["failed_checks"] = failed_checks(out, bool(faults.of(scn).bus_events))
    summary = rec_path.with_suffix(".json")
    summary.write_text(json.dumps(out, indent=2, default=str))
    out["summary_file"] = str(summary)
    return out


def failed_checks(out: dict, bus_faults_injected: bool) -> list[str]:
    """What the run should have shown and did not, each as a reason; [] for a good run. Loss,
    duplicates and reordering count only where the scenario injected no bus faults (there they
    are the point of the run)."""
    f, c = out["frames"], out["comparison"]
    bad = []
    if not bus_faults_injected:
        if f["sent"] != f["expected"]:
            bad.append(f"ENVELOPE frames sent: expected {f['expected']}, but {f['sent']} were sent")
        if f["received"] != f["sent"]:
            bad.append(f"ENVELOPE frames demodulated: expected all {f['sent']} sent, but got {f['received']} "
                       f"({f['sent'] - f['received']} never demodulated)")
        for key in ("lost", "duplicated", "out_of_order", "corrupt", "unconfirmed", "reordered"):
            if f[key]:
                bad.append(f"frames {key.replace('_', ' ')}: expected 0, but got {f[key]}")
        if "metrics_equal" in c and not c["metrics_equal"]:
            bad.append(f"live metrics: expected them equal to the offline run's, but {c.get('live_metrics_note', 'they differ')}")
    not_identical = [n for n, ok in c["bit_identical"].items() if not ok]
    if not_identical:
        bad.append(f"live estimates: expected them bit-identical to the offline path, but {', '.join(not_identical)} are not")
    w = c.get("wire")
    if w is not None and (sum(w["mismatches"].values()) or w["unmatched"]):
        bad.append(f"recorded ESTIMATE frames: expected them equal to the offline estimates, but {sum(w['mismatches'].values())} "
                   f"differ and {w['unmatched']} match no sample")
    for node, r in out["reports"].items():
        if r.get("rx_dropped"):
            bad.append(f"{node}: expected no kernel receive drops, but its buffer overflowed by {r['rx_dropped']} frames")
    files = out["reports"].get("log", {}).get("files", [])
    if len(files) > 1:
        gap_s = sum(f.get("gap_before_s", 0.0) for f in files)
        bad.append(f"recording: expected one file covering the run, but the logger restarted: {len(files)} files "
                   f"({', '.join(Path(f['path']).name for f in files)}), {gap_s:.3f} s between them not recorded")
    for e in out.get("events", []):
        if e.get("event") == "restarted by the bench":
            bad.append(f"{e['node']}: restarted mid-run (exit code {e.get('exit_code')}): what it had not yet handled is lost")
    return bad
