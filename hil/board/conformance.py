"""The conformance suite: does the board on the bus honour the wire contract?

It runs against whatever node sends ENVELOPE (the board, the stand-in board, or the simulator)
through :mod:`hil.bus`, drives it with CONTROL and checks, each with a pass/fail and a reason:

  heartbeat          HEARTBEAT_<node> present, at its DBC cycle time, HbCounter +1 each beat
  dbc_decode         every frame seen is in the DBC, has the DBC's length and decodes; every
                     ENVELOPE carries the right E2E CRC (docs/wire-integrity.md)
  control_start      START starts a run at sample 0 (state RUNNING, HbCtlSeq echoed)
  counter            EnvCounter (the frame index mod 256) advances by 1 per frame, unwrapped by
                     the receive time: monotonic, no gaps, no repeats
  sample_rate        samples per second (counter against time) within tolerance of the configured rate
  control_stop       STOP stops the stream (nothing after a grace time) and the state says STOPPED
  control_configure  a CONFIGURE to another rate takes effect (measured rate and StSampleRateHz)
  recovery           after the suite drops off the bus and comes back, heartbeat and stream are
                     back, the counter went on at the configured rate (no reboot, no stall) and
                     STOP is still obeyed
  board_estimate     where the node runs its own loop: ESTIMATE_BOARD on classic CAN, one per
                     BOARD_ESTIMATE_EVERY envelope frames, for the second sample of the frame it
                     follows, VALID once acquired (a node without one passes: it is optional)

The suite owns the sequence: RESET, CONFIGURE, START, measure, STOP, CONFIGURE at another rate,
START, measure, drop off the bus, come back, STOP, then RESET and CONFIGURE back to the first rate.

Time: the suite reads no clock and never sleeps; all of it passes through the :class:`Clock` it
is given. Rates, heartbeat periods and "later than" are measured on the frames' receive times
(``Frame.t_ns``, wall-clock integer ns), against the clock's ``wall_ns()`` for the moments the
suite acts (a CONTROL sent, a measurement begun, the interruption); how long it waits is measured
on ``monotonic_ns()``. Live, the clock is the machine's (``hil conformance``) and waiting means
blocking on the bus; in tests it is made up, and waiting steps a stand-in board in the same
thread, so a run is deterministic.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field

import numpy as np

from hil.errors import expect
from hil.live.control import Clock
from hil.protocol import counters, wire

log = logging.getLogger(__name__)

COUNTER_MOD = 1 << 16  # EbCounter: a sample index mod 2^16
SAMPLES_PER_FRAME = wire.SAMPLES_PER_ENVELOPE


@dataclass(frozen=True)
class ConformanceOptions:
    node: str = "BOARD"
    sample_rate_hz: float = 10_000.0
    changed_rate_hz: float | None = None  # default: half the sample rate
    rate_tolerance: float = 0.02  # relative
    measure_s: float = 1.5
    interruption_s: float = 0.5
    response_s: float = 0.5  # how long a node may take to act on a CONTROL frame
    stop_grace_s: float = 0.1  # ENVELOPE frames already queued when STOP arrives
    heartbeat_tolerance: float = 0.25  # relative, on the mean period; the longest gap may be 2.5 periods

    def __post_init__(self):
        expect(self.node in wire.NODE_IDS, "node", self.node, f"one of {', '.join(wire.NODE_IDS)}")
        expect(self.sample_rate_hz > 0, "sample_rate_hz", self.sample_rate_hz, "a rate > 0 Hz")
        expect(0 < self.rate_tolerance < 1, "rate_tolerance", self.rate_tolerance, "a fraction between 0 and 1")
        expect(self.measure_s >= 0.3, "measure_s", self.measure_s, "at least 0.3 s (three heartbeats)")
        expect(self.interruption_s >= 0, "interruption_s", self.interruption_s, "a duration >= 0 s")

    @property
    def second_rate_hz(self) -> float:
        return self.changed_rate_hz if self.changed_rate_hz else self.sample_rate_hz / 2


@dataclass
class Check:
    name: str
    passed: bool | None = None  # None: not reached
    reason: str = "not run"
    details: dict = field(default_factory=dict)

    def ok(self, reason: str, **details) -> None:
        if self.passed is None:
            self.passed, self.reason = True, reason
        elif self.passed:  # several passing parts: keep them all
            self.reason += "; " + reason
        self.details.update(details)

    def fail(self, reason: str, **details) -> None:
        if self.passed is not False:
            self.passed, self.reason = False, reason
        self.details.update(details)


CHECKS = ("heartbeat", "dbc_decode", "control_start", "counter", "sample_rate", "control_stop", "control_configure", "recovery",
          "board_estimate")


@dataclass
class Report:
    options: ConformanceOptions
    checks: dict  # name -> Check
    frames_seen: int = 0

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks.values())

    def as_dict(self) -> dict:
        return {"passed": self.passed, "options": asdict(self.options), "frames_seen": self.frames_seen,
                "checks": [asdict(c) for c in self.checks.values()]}


def fit_rate_hz(t_ns, index, bins: int = 10) -> float:
    """Samples per second of a paced source from (receive time, sample index) pairs.

    A frame can leave late (a stalled sender catching up, a busy bus) but never before its sample
    was taken, so the schedule is the lower edge of the points, not their middle: a plain
    least-squares line is pulled by a catch-up burst at either end of the window. Here: a first
    least-squares rate, then in each of ``bins`` time bins the frame least late against it, then
    the Theil-Sen slope (median of pairwise slopes) through those, which tolerates a few bins that
    were late throughout.
    """
    t = (np.asarray(t_ns, dtype=np.int64) - int(t_ns[0])) / 1e9
    k = np.asarray(index, dtype=float)
    rate0 = float(np.polyfit(t, k, 1)[0])
    if t[-1] <= 0 or rate0 <= 0 or k.size < 2 * bins:
        return rate0
    lateness = t - k / rate0
    which = np.minimum((t / t[-1] * bins).astype(int), bins - 1)
    pick = [int(np.flatnonzero(which == b)[np.argmin(lateness[which == b])]) for b in range(bins) if np.any(which == b)]
    tp, kp = t[pick], k[pick]
    slopes = [(kp[j] - kp[i]) / (tp[j] - tp[i]) for i in range(len(pick)) for j in range(i + 1, len(pick)) if tp[j] > tp[i]]
    return float(np.median(slopes)) if slopes else rate0


def _decode(frame_id: int, data: bytes, scaling: bool = True) -> dict | None:
    """Signal values of a frame, or None when it does not decode (dbc_decode reports that; the
    other checks just do not use the frame: a broken board must not break the suite)."""
    try:
        out = wire.decode(frame_id, data, scaling=scaling)
    except Exception:  # cantools raises several error types for a payload it cannot decode
        return None
    return None if out is None else out[1]


class _Listener:
    """Receives everything, remembers it, and answers the suite's questions about it."""

    def __init__(self, open_bus, clock: Clock, node: str):
        self.open_bus = open_bus
        self.clock = clock
        self.bus = open_bus()
        self.frames = []  # every frame received, in order
        self.node = node
        self.hb_id = wire.frame_id(wire.heartbeat_name(node))
        self.st_id = wire.frame_id(wire.status_name(node))
        self.env_id = wire.frame_id(wire.ENVELOPE)
        self.gaps = []  # (from_ns, to_ns) when the suite was off the bus

    def pump(self, duration_s: float) -> list:
        """Receive for ``duration_s``; the frames received."""
        end = self.clock.monotonic_ns() + int(duration_s * 1e9)
        got = []
        while True:
            left = (end - self.clock.monotonic_ns()) / 1e9
            if left <= 0:
                break
            got += self.clock.wait(self.bus, min(left, 0.01))
        self.frames += got
        return got

    def wait_for(self, predicate, timeout_s: float):
        """Receive until a frame satisfies ``predicate`` (that frame) or ``timeout_s`` passes (None)."""
        end = self.clock.monotonic_ns() + int(timeout_s * 1e9)
        while self.clock.monotonic_ns() < end:
            got = self.clock.wait(self.bus, 0.01)
            self.frames += got
            for f in got:
                if predicate(f):
                    return f
        return None

    def heartbeat(self, f):
        if f.frame_id != self.hb_id or len(f.data) != wire.message(wire.heartbeat_name(self.node)).length:
            return None
        return _decode(f.frame_id, f.data)

    def send_control(self, command: str, seq: int, **kw) -> int:
        t = self.clock.wall_ns()
        self.bus.send(wire.frame_id(wire.CONTROL), wire.control_payload(command, self.node, seq=seq, **kw))
        return t

    def reopen(self, off_s: float) -> None:
        t0 = self.clock.wall_ns()
        self.bus.close()
        self.clock.sleep(off_s)
        self.bus = self.open_bus()
        self.gaps.append((t0, self.clock.wall_ns()))

    def close(self) -> None:
        self.bus.close()


def _envelopes(frames, env_id):
    """(receive ns, EnvCounter) of the ENVELOPE frames that carry a counter (a short one may not)."""
    out = []
    for f in frames:
        if f.frame_id == env_id and not f.fd and len(f.data) >= 2:
            v = _decode(env_id, f.data, scaling=False)
            if v is not None and "EnvCounter" in v:
                out.append((f.t_ns, v["EnvCounter"]))
    return out


def _frame_indices(env, rate_hz: float) -> np.ndarray:
    """Full frame indices of (receive ns, EnvCounter) pairs: the 8-bit counter unwrapped against
    the frame before by the receive time at ``rate_hz`` (the first taken as it is)."""
    t = np.array([t for t, _ in env], dtype=np.int64)
    c = np.array([c for _, c in env], dtype=np.int64)
    if c.size == 0:
        return c
    return counters.unwrap_by_time(c, t, SAMPLES_PER_FRAME * 1e9 / rate_hz, wire.envelope_counter_bits(), int(c[0]), int(t[0]))


def _check_board_estimate(check: Check, frames, env) -> None:
    """ESTIMATE_BOARD over the first run: classic, one per BOARD_ESTIMATE_EVERY ENVELOPE frames
    (the first frame of the run included), for the second sample of the frame it follows."""
    eid = wire.frame_id("ESTIMATE_BOARD")
    est = [f for f in frames if f.frame_id == eid]
    if not env:
        check.fail("board_estimate: expected an ENVELOPE stream to check ESTIMATE_BOARD against, but got none")
        return
    if not est:
        check.ok("board_estimate: no on-board loop (no ESTIMATE_BOARD frames): optional, nothing to check")
        return
    if any(f.fd for f in est):
        check.fail("board_estimate: expected ESTIMATE_BOARD as classic CAN (the eCAN has no FD), but got CAN FD frames")
        return
    every = wire.BOARD_ESTIMATE_EVERY
    env_counters = {c for _, c in env}  # frame index mod 256
    got = [(_decode(eid, f.data, scaling=False) or {}) for f in est]
    counters_ = [v.get("EbCounter") for v in got]
    if None in counters_ or counters_[0] != 1:
        check.fail(f"board_estimate: expected the run's first ESTIMATE_BOARD for sample 1 (frame 0's second sample), "
                   f"but got EbCounter {counters_[0]}")
        return
    steps = [(b - a) % COUNTER_MOD for a, b in zip(counters_, counters_[1:])]
    bad = [i for i, d in enumerate(steps) if d != 2 * every]
    if bad:
        i = bad[0]
        check.fail(f"board_estimate: expected EbCounter to advance by {2 * every} samples ({every} frames), but it went from "
                   f"{counters_[i]} to {counters_[i + 1]}", bad_steps=len(bad))
        return
    if any(((c - 1) // SAMPLES_PER_FRAME) % (1 << wire.envelope_counter_bits()) not in env_counters for c in counters_):
        check.fail("board_estimate: expected each ESTIMATE_BOARD to follow an ENVELOPE frame it estimates, but one has none")
        return
    want = -(-len(env) // every)  # frames 0, every, 2 every, ... of those sent
    if abs(len(est) - want) > 1:
        check.fail(f"board_estimate: expected one per {every} ENVELOPE frames ({want} for {len(env)}), but got {len(est)}")
        return
    if not all(int(v.get("EbFlags", 0)) & 1 for v in got[1:]):
        check.fail("board_estimate: expected EbFlags VALID once the loop has seen a sample, but it is missing")
        return
    check.ok(f"board_estimate: {len(est)} ESTIMATE_BOARD frames for {len(env)} ENVELOPE frames, one per {every}, VALID")


def _check_counter(check: Check, env, label: str, rate_hz: float) -> None:
    seen = [c for _, c in env]
    if len(seen) < 2:
        check.fail(f"{label}: expected a stream of ENVELOPE frames, but got {len(seen)}")
        return
    steps = np.diff(_frame_indices(env, rate_hz))
    bad = np.flatnonzero(steps != 1)
    if bad.size:
        i = int(bad[0])
        step = int(steps[i])
        if step == 0:
            what = "repeated"
        elif step < 0:
            what = f"went back by {-step}"
        else:
            what = f"jumped by {step} ({step - 1} frame{'s' if step > 2 else ''}, {SAMPLES_PER_FRAME * (step - 1)} samples missing)"
        check.fail(f"{label}: EnvCounter {what} from {seen[i]} to {seen[i + 1]} "
                   f"(expected +1 per frame); {bad.size} bad steps in {len(seen)} frames",
                   bad_steps=int(bad.size))
        return
    check.ok(f"{label}: {len(seen)} frames, EnvCounter +1 each, no gaps")


def _check_rate(check: Check, env, want_hz: float, tol: float, label: str) -> float | None:
    if len(env) < 10:
        check.fail(f"{label}: expected ENVELOPE frames to measure the rate, but got {len(env)}")
        return None
    t = [t for t, _ in env]
    k = SAMPLES_PER_FRAME * _frame_indices(env, want_hz)
    got = fit_rate_hz(t, k)
    err = got / want_hz - 1.0
    d = {f"{label}_measured_hz": got, f"{label}_configured_hz": want_hz}
    if abs(err) > tol:
        check.fail(f"{label}: measured {got:.1f} samples/s against a configured {want_hz:g} Hz "
                   f"({100 * err:+.1f} %, tolerance {100 * tol:g} %)", **d)
    else:
        check.ok(f"{label}: measured {got:.1f} samples/s, configured {want_hz:g} Hz ({100 * err:+.2f} %)", **d)
    return got


def _check_heartbeat(check: Check, lis: _Listener, period_s: float, tol: float) -> None:
    beats = [(f.t_ns, lis.heartbeat(f)) for f in lis.frames if lis.heartbeat(f) is not None]
    if len(beats) < 3:
        check.fail(f"{wire.heartbeat_name(lis.node)}: expected a heartbeat every {period_s:g} s, but got {len(beats)} in the whole run")
        return
    t = np.array([b[0] for b in beats], dtype=np.int64)
    dt = np.diff(t) / 1e9
    # intervals spanning a time the suite was off the bus say nothing about the node
    keep = np.array([not any(t[i] <= b and t[i + 1] >= a for a, b in lis.gaps) for i in range(dt.size)], dtype=bool)
    dt, cnt = dt[keep], [b[1]["HbCounter"] for b in beats]
    steps = [((cnt[i + 1] - cnt[i]) % 256) for i in range(len(cnt) - 1)]
    steps = [s for s, k in zip(steps, keep) if k]
    mean = float(np.mean(dt)) if dt.size else float("nan")
    d = {"heartbeats": len(beats), "mean_period_s": mean, "max_gap_s": float(np.max(dt)) if dt.size else None}
    if not dt.size:
        check.fail("heartbeat: expected beats outside the interruption, but got none", **d)
    elif abs(mean / period_s - 1) > tol:
        check.fail(f"heartbeat: mean period {1e3 * mean:.1f} ms, expected {1e3 * period_s:g} ms +- {100 * tol:g} %", **d)
    elif np.max(dt) > 2.5 * period_s:
        check.fail(f"heartbeat: a gap of {1e3 * np.max(dt):.0f} ms between beats (period {1e3 * period_s:g} ms)", **d)
    elif any(s != 1 for s in steps):
        bad = next(s for s in steps if s != 1)
        check.fail(f"heartbeat: HbCounter advanced by {bad} between consecutive beats, expected 1", **d)
    else:
        check.ok(f"heartbeat: {len(beats)} beats, mean period {1e3 * mean:.1f} ms (expected {1e3 * period_s:g} ms)", **d)


def _check_decode(check: Check, frames) -> None:
    bad_len, unknown, undecodable, n = {}, {}, {}, 0
    env_id, bad_crc, envelopes = wire.frame_id(wire.ENVELOPE), 0, 0
    for f in frames:
        if f.error or f.remote:
            continue
        n += 1
        m = wire.lookup(f.frame_id)
        if m is None:
            unknown[f.frame_id] = unknown.get(f.frame_id, 0) + 1
            continue
        if len(f.data) != m.length:
            bad_len.setdefault(m.name, (len(f.data), m.length, 0))
            a, b, c = bad_len[m.name]
            bad_len[m.name] = (a, b, c + 1)
            continue
        try:
            m.decode(bytes(f.data), decode_choices=False, scaling=False)
        except Exception as e:  # cantools raises several types; any of them means "does not decode"
            undecodable[m.name] = str(e)
        if f.frame_id == env_id:
            envelopes += 1
            bad_crc += not wire.envelope_valid(f.data)
    if n == 0:
        check.fail("dbc_decode: expected frames from the node to decode, but got none")
    elif bad_len:
        name, (got, want, count) = next(iter(bad_len.items()))
        check.fail(f"dbc_decode: {count} {name} frames with DLC {got}, expected {want} (the DBC's length)",
                   bad_length={k: v[2] for k, v in bad_len.items()})
    elif unknown:
        fid, count = next(iter(unknown.items()))
        check.fail(f"dbc_decode: {count} frames with id 0x{fid:03x}, which is not in the DBC", unknown_ids=[hex(i) for i in unknown])
    elif undecodable:
        name, e = next(iter(undecodable.items()))
        check.fail(f"dbc_decode: a {name} frame does not decode by the DBC: {e}")
    elif bad_crc:
        check.fail(f"dbc_decode: {bad_crc} of {envelopes} ENVELOPE frames with a wrong E2E CRC (byte 0: CRC-8H2F over bytes 1..7 "
                   f"and Data ID {wire.envelope_data_id()})", bad_crc=bad_crc)
    else:
        check.ok(f"dbc_decode: all {n} frames are in the DBC, with its lengths, and decode; every ENVELOPE's CRC is right", frames=n)


class _Suite:
    """One conformance run: the phases in order, each recording into the checks."""

    def __init__(self, open_bus, clock: Clock, options: ConformanceOptions):
        self.o = options
        self.clock = clock
        self.checks = {name: Check(name) for name in CHECKS}
        self.lis = _Listener(open_bus, clock, options.node)
        self.hb_period_s = (wire.message(wire.heartbeat_name(options.node)).cycle_time or 100) / 1e3
        self.control_wait_s = options.response_s + 2 * self.hb_period_s  # act, then say so in a heartbeat
        self._seq = 100

    # --- helpers ------------------------------------------------------------------------------
    def send(self, command: str, **kw) -> tuple[int, int]:
        """Send a CONTROL with the next sequence number: (send time ns, seq)."""
        self._seq = (self._seq + 1) & 0xFF
        return self.lis.send_control(command, self._seq, **kw), self._seq

    def wait_state(self, name: str, seq: int | None = None):
        """The first heartbeat saying ``name`` (and echoing ``seq``), or None."""
        def pred(f):
            hb = self.lis.heartbeat(f)
            return hb is not None and hb["HbState"] == wire.STATES[name] and (seq is None or hb["HbCtlSeq"] == seq)
        return self.lis.wait_for(pred, self.control_wait_s)

    def envelopes_since(self, t_ns: int):
        return _envelopes([f for f in self.lis.frames if f.t_ns >= t_ns], self.lis.env_id)

    def stop_obeyed(self) -> tuple[bool, int]:
        """STOP, then (the node said STOPPED, ENVELOPE frames later than the grace time)."""
        t_stop, seq = self.send("STOP")
        stopped = self.wait_state("STOPPED", seq)
        self.lis.pump(max(0.0, self.o.response_s - (self.clock.wall_ns() - t_stop) / 1e9))
        late = self.envelopes_since(t_stop + int(self.o.stop_grace_s * 1e9))
        return stopped is not None, len(late)

    # --- phases -------------------------------------------------------------------------------
    def reset(self):
        """Find the node's heartbeat, RESET it and configure the first rate; the READY heartbeat."""
        o, lis = self.o, self.lis
        if lis.wait_for(lambda f: lis.heartbeat(f) is not None, 3 * self.hb_period_s + o.response_s) is None:
            self.checks["heartbeat"].fail(f"heartbeat: expected {wire.heartbeat_name(o.node)} within "
                                          f"{3 * self.hb_period_s + o.response_s:g} s, but got none")
        _, seq = self.send("RESET")
        ready = self.wait_state("READY", seq)
        self.send("CONFIGURE", sample_rate_hz=o.sample_rate_hz)
        lis.wait_for(lambda f: False, 2 * self.hb_period_s)  # let the configuration land
        return ready

    def first_run(self, ready) -> None:
        """START: a run from sample 0; then the counter and the rate over measure_s."""
        o, lis, st = self.o, self.lis, self.checks["control_start"]
        t_start, seq = self.send("START")
        first = lis.wait_for(lambda f: f.frame_id == lis.env_id and not f.fd, o.response_s)
        running = self.wait_state("RUNNING", seq)
        if ready is None:
            st.fail("control_start: expected the node READY after RESET (HbCtlSeq echoing it), but it never said so")
        if first is None:
            st.fail(f"control_start: expected ENVELOPE frames within {o.response_s:g} s of START, but got none")
        else:
            c0 = (_decode(lis.env_id, first.data, scaling=False) or {}).get("EnvCounter")
            if c0 != 0:
                st.fail(f"control_start: expected the first ENVELOPE of a run to carry EnvCounter 0, but got {c0}")
        if running is None:
            st.fail("control_start: expected HbState RUNNING with HbCtlSeq echoing the START, but the heartbeat never said so")
        st.ok(f"control_start: streaming {((first.t_ns if first else t_start) - t_start) / 1e6:.1f} ms after START, "
              "from sample 0, state RUNNING")
        t_measure = self.clock.wall_ns()
        lis.pump(o.measure_s)
        env = self.envelopes_since(t_start)
        _check_counter(self.checks["counter"], env, "first run", o.sample_rate_hz)
        _check_board_estimate(self.checks["board_estimate"], [f for f in lis.frames if f.t_ns >= t_start], env)
        _check_rate(self.checks["sample_rate"], [e for e in env if e[0] >= t_measure], o.sample_rate_hz, o.rate_tolerance, "first_run")

    def stop(self) -> None:
        stopped, late = self.stop_obeyed()
        sp = self.checks["control_stop"]
        if late:
            sp.fail(f"control_stop: {late} ENVELOPE frames arrived more than {self.o.stop_grace_s:g} s after STOP")
        if not stopped:
            sp.fail("control_stop: expected HbState STOPPED with HbCtlSeq echoing the STOP, but the heartbeat never said so")
        sp.ok(f"control_stop: no ENVELOPE later than {self.o.stop_grace_s:g} s after STOP, state STOPPED")

    def configure(self) -> tuple[int, float | None]:
        """CONFIGURE the second rate and START: the rate measured and reported. (start ns, measured rate)."""
        o, lis, cf = self.o, self.lis, self.checks["control_configure"]
        r2 = o.second_rate_hz
        _, seq = self.send("CONFIGURE", sample_rate_hz=r2)
        if lis.wait_for(lambda f: (lis.heartbeat(f) or {}).get("HbCtlSeq") == seq, self.control_wait_s) is None:
            cf.fail(f"control_configure: expected HbCtlSeq to echo the CONFIGURE ({seq}), but it never did")
        t_start, seq = self.send("START")
        self.wait_state("RUNNING", seq)
        t_measure = self.clock.wall_ns()
        lis.pump(o.measure_s)
        env = self.envelopes_since(t_start)
        _check_counter(self.checks["counter"], env, "second run", r2)
        got = _check_rate(cf, [e for e in env if e[0] >= t_measure], r2, o.rate_tolerance, "second_run")
        pages = [_decode(f.frame_id, f.data) or {} for f in lis.frames
                 if f.frame_id == lis.st_id and f.t_ns >= t_measure and len(f.data) == 8]
        rates = [p["StSampleRateHz"] for p in pages if p.get("StPage") == 0 and "StSampleRateHz" in p]
        cf.details["reported_sample_rate_hz"] = rates[-1] if rates else None
        if not rates:
            cf.fail(f"control_configure: expected {wire.status_name(o.node)} page 0 (StSampleRateHz), but got none")
        elif rates[-1] != round(r2):
            cf.fail(f"control_configure: {wire.status_name(o.node)} reports StSampleRateHz {rates[-1]:g}, expected {r2:g}")
        if got is not None:
            cf.ok(f"control_configure: the rate changed to {got:.1f} samples/s (configured {r2:g} Hz), "
                  f"StSampleRateHz {rates[-1] if rates else '?'}")
        return t_start, got

    def recovery(self, t_start: int, measured_hz: float | None) -> None:
        """Drop off the bus while the node runs, come back: is it still there, still counting?"""
        o, lis, rc = self.o, self.lis, self.checks["recovery"]
        before = self.envelopes_since(t_start)
        beats = [(f.t_ns, lis.heartbeat(f)["HbUptime"]) for f in lis.frames if lis.heartbeat(f) is not None]
        lis.reopen(o.interruption_s)
        t_back = self.clock.wall_ns()
        hb_back = lis.wait_for(lambda f: lis.heartbeat(f) is not None, self.control_wait_s)
        lis.pump(0.5)
        after = self.envelopes_since(t_back)
        if hb_back is None:
            rc.fail(f"recovery: expected {wire.heartbeat_name(o.node)} again within {self.control_wait_s:g} s of coming back, but got none")
        elif not after:
            rc.fail("recovery: expected ENVELOPE frames again after the interruption, but got none")
        elif not before:
            rc.fail("recovery: no ENVELOPE frames before the interruption to compare with")
        else:
            hb = lis.heartbeat(hb_back)
            # Did the node keep sampling on schedule while the suite was away? Against the rate
            # measured just before (whether that rate is right is sample_rate's question), the
            # schedule is the lower edge of (time - index / rate): frames leave late, never early.
            # The least-late frame after coming back must sit on the schedule kept before.
            rate = measured_hz if measured_hz else o.second_rate_hz
            # the counter across the gap by the receive time: frames are due on the schedule kept before
            k = SAMPLES_PER_FRAME * _frame_indices(before + after, rate)
            t = np.array([t for t, _ in before] + [t for t, _ in after], dtype=np.int64)
            offset_s = (t - t[0]) / 1e9 - (k - k[0]) / rate
            drift_s = float(np.min(offset_s[len(before):]) - np.min(offset_s[:len(before)]))
            dt_s = (after[0][0] - before[-1][0]) / 1e9
            slack_s = 0.05 + o.rate_tolerance * dt_s  # 50 ms of arrival jitter, plus the rate tolerance
            d = {"off_s": dt_s, "samples_across": int(k[len(before)] - k[len(before) - 1]), "schedule_drift_s": drift_s}
            # uptime must have gone on (at least 80 % of the wall time, less 0.2 s of heartbeat phase)
            up_ok = not beats or hb["HbUptime"] >= beats[-1][1] + 0.8 * (hb_back.t_ns - beats[-1][0]) / 1e9 - 0.2
            if hb["HbState"] != wire.STATES["RUNNING"]:
                rc.fail(f"recovery: after the interruption the node says {wire.STATE_NAMES.get(hb['HbState'], hb['HbState'])}, expected RUNNING", **d)
            elif not up_ok:
                rc.fail(f"recovery: HbUptime went from {beats[-1][1]:g} s to {hb['HbUptime']:g} s across the interruption: the node restarted", **d)
            elif abs(drift_s) > slack_s:
                what = "behind" if drift_s > 0 else "ahead of"
                rc.fail(f"recovery: after {dt_s:.2f} s off the bus the counter is {1e3 * abs(drift_s):.0f} ms {what} the schedule "
                        f"it kept before at {rate:.0f} samples/s (tolerance {1e3 * slack_s:.0f} ms): the node stalled or "
                        "restarted its count", **d)
            else:
                rc.ok(f"recovery: back after {dt_s:.2f} s, the counter on the schedule it kept before "
                      f"({1e3 * drift_s:+.1f} ms, {d['samples_across']} samples across the gap)", **d)
        _check_counter(self.checks["counter"], after, "after the interruption", measured_hz or o.second_rate_hz)
        stopped, late = self.stop_obeyed()
        if not stopped or late:
            rc.fail(f"recovery: STOP after the interruption not obeyed ({late} ENVELOPE frames later than {o.stop_grace_s:g} s)")
            self.checks["control_stop"].fail(f"control_stop: STOP after the interruption not obeyed ({late} late ENVELOPE frames)")

    def restore(self) -> None:
        """Leave the node as found: READY at the first rate."""
        self.send("RESET")
        self.send("CONFIGURE", sample_rate_hz=self.o.sample_rate_hz)
        self.lis.pump(2 * self.hb_period_s)


def run(open_bus, clock: Clock, options: ConformanceOptions = ConformanceOptions()) -> Report:
    """Run the suite. ``open_bus()`` opens a fresh :class:`hil.bus.interface.BusLike` (called
    again to come back after the interruption); ``clock`` is how time passes (:class:`Clock`)."""
    suite = _Suite(open_bus, clock, options)
    try:
        ready = suite.reset()
        suite.first_run(ready)
        suite.stop()
        t_start, measured_hz = suite.configure()
        suite.recovery(t_start, measured_hz)
        suite.restore()
    finally:
        suite.lis.close()
    _check_heartbeat(suite.checks["heartbeat"], suite.lis, suite.hb_period_s, options.heartbeat_tolerance)
    _check_decode(suite.checks["dbc_decode"], suite.lis.frames)
    return Report(options, suite.checks, len(suite.lis.frames))
