"""Which ENVELOPE frames reach the loops, and how every other one is counted.

One implementation for the live demodulator (:class:`hil.live.demodulator.DemodulatorNode`, frame
by frame) and the recording reader (:mod:`hil.recording.reader`, whole arrays through the same
state machine with a vectorised fast path for stretches in order), so the counts the node reports
and the counts ``hil report`` computes from a recording of the same frames agree by construction.
Pure: no clock, no bus; receive times are handed in (integer ns).

A frame is offered with its receive time, its EnvCounter and whether it is intact (DLC 8 and the
E2E CRC right: :func:`hil.protocol.wire.envelope_valid`, :func:`hil.protocol.e2e.valid_rows`):

- not intact: **corrupt**. Counted; never reaches a loop and never touches the sequence state (its
  counter cannot be trusted). Its samples are not there, so the gap it leaves is counted lost.
- intact, its index equal to the one expected: **processed**. The index: a counter congruent to
  the expected frame's is the expected frame, however long the silence before it (a sender that
  stalled resumes with its backlog: on this machine the Python simulator falls up to ~80 ms behind
  under load, 400 frame periods); any other counter is unwrapped by the receive time
  (:func:`hil.protocol.counters.nearest_by_time`), which reads a gap of any length right. What
  this misreads: a gap of lost frames of exactly a multiple of 256 (taken as no gap), and a sender
  that stalls more than 128 frame periods *and* loses frames just then.
- intact and behind: **duplicated** when that index was processed, **out of order** otherwise
  (dropped: the loops have moved on; if it had been counted lost it is taken off the lost count,
  so "lost" counts frames that never arrived and can never go negative).
- intact and ahead: **held**, not acted on, until the frames after it say what it was:
  - a frame further ahead (its successor, or a later one when that was lost too): the jump is
    confirmed; the frames in between are **lost**, the loops coast through them, and both frames
    are processed;
  - the expected frame, the first since the held one: processed; if the held frame is now the
    expected one (two frames swapped on the way) it is processed next, in order, and counted
    **reordered**; if it is still ahead, it waits for one more frame (a stream of late frames
    interleaved with the on-time one: a delay fault);
  - the expected frame, a second time: processed, and the held frame is **unconfirmed**: discarded;
  - the held frame again: duplicated; a frame behind: as above, the held frame still waits;
  - another frame ahead: the held frame is unconfirmed, and the new one is held instead.
  A frame that passes the CRC by chance (a random payload does with probability 1/256) can so
  never move the sequence by itself: the genuine frame after it is behind it, not ahead. What it
  can still do is be taken for a frame the stream expects anyway: the expected one, or the
  successor of the frame after it (a swap), when its counter happens to be that one, 1/256 of the
  CRC-passing ones each (about 2 in 65 536 random frames); or fill a gap of lost frames it
  happens to land in, which the genuine frame after the gap then confirms.
  (Confirming by the immediate successor only would discard every genuine frame after a gap
  whose successor was lost too: under random loss at rate p, a fraction p of them.)
- A sender's own count of the frames it produced (STATUS page 0 StFramesSent plus page 2
  StFramesLost, which the simulator and the board send) confirms a held frame it covers (the
  stream's last frame after a gap has no successor to confirm it), and, in :meth:`summary`, counts
  the frames it sent after the last one received as lost (a recording that misses its last
  frames). A held frame nothing has confirmed counts as unconfirmed in :meth:`summary`; it stays
  held (a stream that resumes resolves it), so a summary changes nothing.

Without START there is nothing to expect: the first intact frame is held like any jump ahead, and
only its immediate successor confirms it (with no sequence yet, two consecutive counters are the
only evidence that a frame is not a stray one). START expects frame 0; RESET forgets the sequence.
Joining a stream mid-run (a restarted demodulator), the counter says where it is only modulo 256
frames: the first counts from the sender's STATUS (or, in a recording, its first TRUTH frame)
place it, and if frames were processed before, the whole sequence moves by the multiple of 256
frames the sender's count says (:attr:`Sequence.realigned`; the callers move what they stored).

Every intact frame ends in exactly one of processed, duplicated, out of order, unconfirmed or
(for the one waiting) held: ``received == corrupt + processed + duplicated + out_of_order +
unconfirmed + held``; reordered frames are among the processed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hil.core import kernels
from hil.protocol import counters

#: frames whose fate (processed or lost) is remembered, for telling duplicates from late frames;
#: more than the +-128 frames a counter of 8 bits reaches around its expected index
WINDOW = 1024
_SEEN, _LOST, _LATE = 1, 2, 3
BULK_MIN = 256  # frames the fast path looks at first; doubles while the stream stays in order
BULK_MAX = 1 << 16


@dataclass
class Counts:
    """ENVELOPE frames by what became of them, since START (or RESET, or the start)."""

    received: int = 0  # every frame offered, intact or not
    processed: int = 0  # demodulated (reordered ones included)
    lost: int = 0  # never received: the gaps before processed frames, less late arrivals
    duplicated: int = 0
    out_of_order: int = 0
    corrupt: int = 0  # DLC != 8 or CRC wrong
    unconfirmed: int = 0  # intact, ahead, not confirmed by the frame after it: discarded
    reordered: int = 0  # arrived after their successor, processed in order

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: the keys of :meth:`Sequence.summary`, in the order reports print them
COUNT_KEYS = tuple(f.name for f in dataclasses.fields(Counts))


class Release(NamedTuple):
    """A frame to demodulate now, in this order."""

    item: object  # what the caller offered with it
    frame: int  # its full frame index
    missing: int  # frames missing just before it: the gap to coast through first


class Held(NamedTuple):
    frame: int
    t_ns: int
    item: object
    waited: bool = False  # an expected frame was processed since it came


class Sequence:
    """The acceptance state machine of one ENVELOPE stream (see the module's description).

    ``frame_period_ns``: the sender's frame period (2 / sample rate), for unwrapping the counter by
    the receive time; None unwraps by the counter alone (nearest to the expected index).
    ``counter_bits``: EnvCounter's width. ``anchor``: a frame index to unwrap the first counter
    near when nothing else says where the stream is (a recording's first TRUTH frame)."""

    def __init__(self, frame_period_ns: float | None, counter_bits: int, expected: int | None = None,
                 anchor: int | None = None):
        if frame_period_ns is not None and not frame_period_ns > 0:
            raise ValueError(f"frame_period_ns: expected a period > 0 ns or None, but got {frame_period_ns!r}")
        self.period_ns = frame_period_ns
        self.bits = int(counter_bits)
        self.given_anchor = anchor
        self.restart(expected)

    # --- control ------------------------------------------------------------------------------
    def restart(self, expected: int | None) -> None:
        """A new run: START expects frame 0 (``expected=0``), RESET nothing (None). Counts cleared."""
        self.counts = Counts()
        self.expected = expected  # the next frame index to process; None: no reference yet
        self.ref: tuple[int, int] | None = None  # (frame, receive ns) of the last frame processed
        self.held: Held | None = None
        self.sender_frames: int | None = None  # frames the sender says it produced
        self._senders: dict = {}
        self.stopped = False
        self.anchor: tuple[int, int | None] | None = None if self.given_anchor is None else (self.given_anchor, None)
        self.placed = expected is not None or self.anchor is not None  # the full index known, not only mod 2^bits
        self.realigned = 0  # frames the sequence was moved by when a sender's count placed it
        self._mark_frame = np.full(WINDOW, -1 << 62, np.int64)
        self._mark = np.zeros(WINDOW, np.int8)

    def stop(self) -> None:
        self.stopped = True

    def configure_allowed(self) -> bool:
        """A CONFIGURE may change the rate: nothing processed since START, or the run stopped."""
        return self.counts.processed == 0 or self.stopped

    # --- frames -------------------------------------------------------------------------------
    def index(self, counter: int, t_ns: int) -> int:
        """The full frame index of a counter received at ``t_ns``, against what the stream has shown."""
        if self.expected is not None and (int(counter) - self.expected) % (1 << self.bits) == 0:
            return self.expected  # the next frame, whatever the time since the last one
        if self.ref is not None:
            ref, ref_t = self.ref
        elif self.held is not None:
            ref, ref_t = self.held.frame, self.held.t_ns
        elif self.expected is not None:
            return counters.nearest(counter, self.expected, self.bits)
        elif self.anchor is not None:
            a, a_t = self.anchor
            if a_t is None or self.period_ns is None:
                return counters.nearest(counter, a, self.bits)
            return counters.nearest_by_time(counter, a, a_t, t_ns, self.period_ns, self.bits)
        else:
            return int(counter)
        if self.period_ns is None:
            return counters.nearest(counter, ref + 1, self.bits)
        return counters.nearest_by_time(counter, ref, ref_t, t_ns, self.period_ns, self.bits)

    def offer(self, t_ns: int, counter: int, valid: bool, item=None) -> list[Release]:
        """One ENVELOPE frame, in arrival order: what to demodulate now (possibly frames held earlier)."""
        c = self.counts
        c.received += 1
        if not valid:
            c.corrupt += 1
            return []
        f = self.index(counter, t_ns)
        e, h = self.expected, self.held
        if h is None:
            if e is not None and f == e:
                return [self._process(f, t_ns, item, 0)]
            if e is not None and f < e:
                self._behind(f)
            else:
                self.held = Held(f, t_ns, item)
            return []
        if f > h.frame and (e is not None or f == h.frame + 1):  # the jump is confirmed (frames between the two lost too)
            self.held = None
            return [self._process(h.frame, h.t_ns, h.item, 0 if e is None else h.frame - e),
                    self._process(f, t_ns, item, f - h.frame - 1)]
        if e is not None and f == e:
            out = [self._process(f, t_ns, item, 0)]
            self.held = None
            if not h.waited and h.frame == self.expected:  # the two were swapped on the way: back in order
                c.reordered += 1
                out.append(self._process(h.frame, h.t_ns, h.item, 0))
            elif not h.waited:  # still ahead: its successor may come next
                self.held = h._replace(waited=True)
            else:
                c.unconfirmed += 1
            return out
        if f == h.frame:
            c.duplicated += 1
        elif e is not None and f < e:
            self._behind(f)
        else:
            c.unconfirmed += 1
            self.held = Held(f, t_ns, item)
        return []

    def sender_report(self, node: str, sent: int | None = None, lost: int | None = None, t_ns: int | None = None) -> list[Release]:
        """A sender's STATUS, received at ``t_ns``: StFramesSent (page 0) or StFramesLost (page 2)
        of ``node``. Frames it produced = sent + lost; a held frame below that is confirmed (and
        released). A sequence not yet placed is placed by it (see the module's description)."""
        s = self._senders.setdefault(node, [0, 0])
        if sent is not None:
            s[0] = int(sent)
        if lost is not None:
            s[1] = int(lost)
        self.sender_frames = max(a + b for a, b in self._senders.values())
        if not self.placed and sent is not None and t_ns is not None and self.period_ns is not None:
            self._place(self.sender_frames, t_ns)
        h = self.held
        if h is None or h.frame >= self.sender_frames:
            return []
        self.held = None
        return [self._process(h.frame, h.t_ns, h.item, 0 if self.expected is None else h.frame - self.expected)]

    def offer_in_order(self, t_ns, counter, valid) -> int:
        """The leading frames of a few (lists in arrival order) that :meth:`offer` would take one by
        one as they come, taken together: while nothing is held, intact frames whose counters
        count on from the expected frame's (each the expected one: processed, no gap) and corrupt
        frames among them. Returns how many were taken; the intact ones among them are frames
        ``expected``, ``expected + 1``, ... (read ``expected`` before the call), and the caller
        offers the rest with :meth:`offer`. Counts and state end as :meth:`offer` frame by frame
        leaves them (tested); the scalar twin of :meth:`offer_many`'s fast path, for the live
        node's ticks of a few frames, where numpy's per-call cost is more than the frames'."""
        if self.held is not None or self.expected is None:
            return 0
        e, m = self.expected, (1 << self.bits) - 1
        taken = intact = 0
        t_last = 0
        for t, c, ok in zip(t_ns, counter, valid):
            if ok:
                if (int(c) - (e + intact)) & m:
                    break
                intact += 1
                t_last = t
            taken += 1
        if not taken:
            return 0
        c = self.counts
        c.received += taken
        c.corrupt += taken - intact
        if intact > 32:
            self._process_run(np.arange(e, e + intact, dtype=np.int64), int(t_last))
        elif intact:
            for f in range(e, e + intact):
                self._mark_frame[f % WINDOW] = f
                self._mark[f % WINDOW] = _SEEN
            self.expected = e + intact
            self.ref = (e + intact - 1, int(t_last))
            c.processed += intact
        return taken

    def offer_many(self, t_ns, counter, valid, first_item: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Many frames in arrival order, exactly as :meth:`offer` one by one, with ``first_item +
        position`` as each one's item: the releases as arrays (items, frames, missing). Stretches
        of frames in order (corrupt ones among them) are taken whole, in one compiled pass: an intact frame
        whose counter is the expected one's is the expected frame (:meth:`index`), so a stretch is
        the intact frames counting on from the expected one, whatever their times."""
        t = np.asarray(t_ns, dtype=np.int64)
        cn = np.asarray(counter, dtype=np.int64)
        v = np.asarray(valid, dtype=bool)
        n = int(cn.size)
        items, frames, missing = [], [], []
        i, window = 0, BULK_MIN
        while i < n:
            if self._can_bulk():
                j = min(n, i + window)
                k, stop = kernels.intact_in_step(cn, v, i, j, self.expected, self.bits)  # k intact in order; [i, stop) taken whole
                if stop > i:
                    vi = np.flatnonzero(v[i:stop]) + i
                    u = self.expected + np.arange(k, dtype=np.int64)
                    self.counts.received += stop - i
                    self.counts.corrupt += stop - i - k
                    if k:
                        self._process_run(u[:k], int(t[vi[k - 1]]))
                        items.append(first_item + vi[:k])
                        frames.append(u[:k])
                        missing.append(np.zeros(k, np.int64))
                    i = stop
                    window = min(2 * window, BULK_MAX) if stop == j else BULK_MIN
                    if stop == j:
                        continue
            for r in self.offer(int(t[i]), int(cn[i]), bool(v[i]), first_item + i):
                items.append(np.array([r.item], np.int64))
                frames.append(np.array([r.frame], np.int64))
                missing.append(np.array([r.missing], np.int64))
            i += 1
        if not items:
            z = np.zeros(0, np.int64)
            return z, z.copy(), z.copy()
        return np.concatenate(items), np.concatenate(frames), np.concatenate(missing)

    def summary(self) -> dict:
        """The counts as a receiver reports them now: a frame still held counts as unconfirmed,
        and frames the sender says it produced after the last one expected count as lost. Changes
        nothing (the held frame goes on waiting)."""
        c = dataclasses.replace(self.counts)
        if self.held is not None:
            c.unconfirmed += 1
        if self.sender_frames is not None and self.expected is not None:
            c.lost += max(0, self.sender_frames - self.expected)
        return c.as_dict()

    # --- internals ----------------------------------------------------------------------------
    def _place(self, produced: int, t_ns: int) -> None:
        """The sender has produced frames 0 .. produced - 1 by ``t_ns``: the frame last seen, received
        ``dt`` before, is about produced - 1 - dt / period; move the sequence by the multiple of
        2^bits frames that puts it there."""
        seen = self.ref if self.ref is not None else (self.held[:2] if self.held is not None else None)
        if seen is None:
            self.anchor = (produced, t_ns)
            self.placed = True
            return
        where = produced - 1 - counters.frames_elapsed(t_ns - seen[1], self.period_ns)
        if where < 0:  # a count that cannot be right (fewer frames than the one seen): wait for another
            return
        self.placed = True
        m = 1 << self.bits
        d = m * int(round((where - seen[0]) / m))
        if d == 0:
            return
        self.realigned += d
        self.expected = None if self.expected is None else self.expected + d
        self.ref = None if self.ref is None else (self.ref[0] + d, self.ref[1])
        self.held = None if self.held is None else self.held._replace(frame=self.held.frame + d)
        known = self._mark_frame > -(1 << 61)
        frames, marks = self._mark_frame[known] + d, self._mark[known]
        self._mark_frame = np.full(WINDOW, -1 << 62, np.int64)
        self._mark = np.zeros(WINDOW, np.int8)
        self._mark_frame[frames % WINDOW] = frames
        self._mark[frames % WINDOW] = marks

    def _can_bulk(self) -> bool:
        return self.held is None and self.expected is not None

    def _mark_lost(self, first: int, stop: int) -> None:
        lo = max(first, stop - WINDOW)
        if stop > lo:
            k = np.arange(lo, stop, dtype=np.int64)
            self._mark_frame[k % WINDOW] = k
            self._mark[k % WINDOW] = _LOST

    def _process(self, f: int, t_ns: int, item, gap: int) -> Release:
        c = self.counts
        if gap > 0:
            c.lost += gap
            self._mark_lost(f - gap, f)
        self._mark_frame[f % WINDOW] = f
        self._mark[f % WINDOW] = _SEEN
        self.expected = f + 1
        self.ref = (f, t_ns)
        c.processed += 1
        return Release(item, f, gap)

    def _process_run(self, u: np.ndarray, t_last_ns: int) -> None:
        tail = u[-WINDOW:]
        self._mark_frame[tail % WINDOW] = tail
        self._mark[tail % WINDOW] = _SEEN
        self.expected = int(u[-1]) + 1
        self.ref = (int(u[-1]), t_last_ns)
        self.counts.processed += int(u.size)

    def _behind(self, f: int) -> None:
        c = self.counts
        known = self._mark_frame[f % WINDOW] == f
        mark = int(self._mark[f % WINDOW]) if known else 0
        if mark in (_SEEN, _LATE):
            c.duplicated += 1
        elif mark == _LOST:
            c.out_of_order += 1
            c.lost -= 1
            self._mark[f % WINDOW] = _LATE
        else:  # before the stream's first frame, or beyond what is remembered: late, never counted lost
            c.out_of_order += 1
