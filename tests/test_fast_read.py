"""Issue 13's fast path gives what the whole-array path gave.

Reading by channel (worker threads, the chunks' frames sorted into the channels a command needs)
equals taking the same channels from every frame read whole; decoding from them equals decoding
the whole frames, column for column; the run's lazy columns equal their arrays, slice for slice;
the sequence check's spans (STATUS applied after a span all in order) equal splitting at every
STATUS; the report's one-pass scan of a long run equals the whole-array report to rounding (the
tolerances below say which rounding); the replay's block-by-block fast path (one DemodulatorBank
call per block, in one or two processes, with or without its estimates held) equals the batch
demodulation bit for bit; the exact np.mod by 2 pi equals numpy's on values chosen to break it.

"Long" is forced small here (report.SMALL and the block sizes monkeypatched), so the reference
recording (20 000 samples) takes the long-run code; the benchmark (benchmarks/bench_recordings.py)
runs the same code on an hour.
"""

import dataclasses
import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from hil import offline
from hil.analysis import replay, report
from hil.bus.interface import Frame
from hil.core import kernels, metrics
from hil.errors import TooLarge, UsageError
from hil.protocol import e2e, wire
from hil.recording import framebatch, mcap_io, model
from hil.recording import reader as recording

ROOT = Path(__file__).resolve().parent.parent
REF = ROOT / "recordings" / "reference" / "paper-case2.mcap"
COLUMNS = ("t_ns", "id", "flags", "length", "data", "before")


def _same_frames(a: framebatch.Frames, b: framebatch.Frames) -> None:
    for name in COLUMNS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.shape == y.shape and np.array_equal(x, y), name


def _same_counts(a: framebatch.Counts, b: framebatch.Counts) -> None:
    assert (a.total, a.extended, a.extended_any, a.wide, a.first_t_ns, a.every_wide) == (b.total, b.extended, b.extended_any, b.wide,
                                                                                         b.first_t_ns, b.every_wide)
    assert np.array_equal(a.standard, b.standard) and np.array_equal(a.every, b.every)
    assert a.first_whole.keys() == b.first_whole.keys()
    for k in a.first_whole:
        assert a.first_whole[k] == b.first_whole[k], k


def _odd_recording(path: Path) -> Path:
    """Frames a bench does not send but a bus can carry: extended and error frames on ENVELOPE's id,
    an FD ENVELOPE of 12 bytes (widening its rows), short ones, a 'standard' id above 0x7FF, a
    frames batch on a channel that is no frames channel; in small chunks."""
    with mcap_io.Recorder(path, chunk_size=4096, record_span_s=0.001) as rec:
        for j in range(600):
            t = 1_000_000 + 200_000 * j
            env = wire.envelope_payload(2 * j, (2048 + j % 9, 100), (4000, 7 + j % 3))
            batch = [Frame(0x100, env, False, t)]
            if j % 50 == 7:
                batch.append(Frame(0x100, env + bytes(4), True, t + 1))  # FD, 12 bytes: corrupt, and a wider row
            if j % 61 == 3:
                batch.append(Frame(0x100, env[:5], False, t + 2))  # short
            if j % 70 == 9:
                batch.append(Frame(0x100, env, False, t + 3, extended=True))  # not ENVELOPE: 29-bit
            if j % 90 == 1:
                batch.append(Frame(0x100, b"", False, t + 4, False, False, True))  # an error frame
            if j % 45 == 2:
                batch.append(Frame(0x7FF, b"\x01", False, t + 5))  # unknown to the DBC
            rec.write_batch(batch)
            if j in (300, 599):  # a frames batch where none belongs, mid-file and last
                stray = rec._writer.register_channel("/not/frames", "json", 0)
                rec._writer.add_message(stray, t + 6, framebatch.pack([t + 6], [0x100], [0], [env]), t + 6, j)
    return path


@pytest.fixture(scope="module")
def odd(tmp_path_factory):
    return _odd_recording(tmp_path_factory.mktemp("odd") / "odd.mcap")


@pytest.mark.parametrize("which", ["reference", "odd"])
@pytest.mark.parametrize("workers", [1, 3])
def test_reading_by_channel_is_taking_the_channels_of_every_frame(which, workers, odd, monkeypatch):
    path = REF if which == "reference" else odd
    monkeypatch.setattr(mcap_io, "READ_WORKERS", workers)
    sel = recording.selection()
    got = mcap_io.read_channels(path, sel)
    whole = mcap_io.read_recording(path)
    channels, counts = framebatch.channels_of(whole.frames, sel)
    assert got.channels.keys() == channels.keys()
    for name in channels:
        _same_frames(got.channels[name], channels[name])
    _same_counts(got.counts, counts)
    assert (got.warnings, got.metadata, got.topics, got.frame_count, got.complete) == (whole.warnings, whole.metadata, whole.topics,
                                                                                        whole.frame_count, whole.complete)
    if which == "odd":  # what the odd frames do to the rows: widened to the FD frame's 12 bytes, zero padded
        env = got.channels[wire.ENVELOPE]
        assert env.data.shape[1] == 12 and not env.data[env.length == 8, 8:].any()
        assert got.counts.extended == 9 and got.counts.wide == {} and got.counts.standard[0x7FF] == 14


def _same_channels(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        _same_frames(a[name], b[name])
        assert (a[name].side is None) == (b[name].side is None), name
        if a[name].side is not None:
            assert np.array_equal(np.asarray(a[name].side), np.asarray(b[name].side)), name


def test_a_stray_batch_mid_file_stops_the_reading_threads_writing_rows_and_the_read_is_the_same(odd, monkeypatch):
    """The reading threads place each chunk's rows after the chunks before it; a batch on a
    channel that is no frames channel (learnt only in file order) moves every row after it, so
    the read stops placing there and writes the rest itself: the same channels as the whole read."""
    stops = []
    real = framebatch.Placing.stop

    def stop(self):
        stops.append(self.col.filled[0])
        return real(self)
    monkeypatch.setattr(framebatch.Placing, "stop", stop)
    monkeypatch.setattr(mcap_io, "READ_WORKERS", 3)
    sel = recording.selection()
    got = mcap_io.read_channels(odd, sel)
    channels, counts = framebatch.channels_of(mcap_io.read_recording(odd).frames, sel)
    _same_channels(got.channels, channels)
    _same_counts(got.counts, counts)
    assert stops and 0 < stops[0] < len(channels[wire.ENVELOPE])  # it stopped mid-file, and had placed rows before


def _unchunked(src: Path, path: Path) -> Path:
    """``src``'s messages again, every one a record of its own (no chunks)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f, path.open("wb") as out:
        reader, writer = make_reader(f), Writer(out, use_chunking=False)
        writer.start()
        ids = {}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in ids:
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, 0)
            writer.add_message(ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        writer.finish()
    return path


def test_frames_outside_chunks_are_placed_by_the_reading_thread_in_file_order(odd, tmp_path, monkeypatch):
    """A file without chunks: each frames message is gathered, placed and written by the thread
    that reads the file, in turn with nothing else: the same channels as the whole read."""
    import threading

    path = _unchunked(odd, tmp_path / "unchunked.mcap")
    sel = recording.selection()
    here, real = [], framebatch.Placing.place

    def place(self, slot, piece):
        here.append(threading.current_thread() is threading.main_thread())
        return real(self, slot, piece)
    monkeypatch.setattr(framebatch.Placing, "place", place)
    got = mcap_io.read_channels(path, sel)
    assert len(here) == got.topics[mcap_io.FRAMES_TOPIC] > 50 and all(here)  # every frames message, placed here
    whole = mcap_io.read_recording(path)
    channels, counts = framebatch.channels_of(whole.frames, sel)
    assert len(whole.frames) == len(mcap_io.read_recording(odd).frames)
    _same_channels(got.channels, channels)
    _same_counts(got.counts, counts)


def _cut(frames: framebatch.Frames, sel, sizes) -> list:
    """``frames`` as pieces of ``sizes`` frames in turn (the last one shorter), each gathered
    from a batch of its own as a chunk's are."""
    out, a, i = [], 0, 0
    while a < len(frames):
        part = frames.select(slice(a, a + sizes[i % len(sizes)]))
        raw, at, k = framebatch.batch_spans(framebatch.pack_arrays(part.t_ns, part.id, part.flags, part.length, part.data))
        out.append(framebatch.gather(raw, at, k, sel))
        a, i = a + len(part), i + 1
    return out


def _placed_by_threads(pieces, sel, workers=3, seed=0):
    """A Collector given ``pieces`` in order as the reading pipeline gives them, their rows
    placed by ``workers`` threads that finish in a shuffled order (random sleeps): every third
    slot with no piece (passed), every fifth piece placed by this thread (as a message outside
    chunks is). Returns (channels, counts, how many pieces the threads wrote and this one)."""
    import random
    import time
    from concurrent.futures import ThreadPoolExecutor

    rng = random.Random(seed)
    col = framebatch.Collector(sel)
    placing, written = framebatch.Placing(col), {"threads": 0, "here": 0}

    def place(slot, piece, delay):
        time.sleep(delay)
        return placing.place(slot, piece)
    with ThreadPoolExecutor(workers) as pool:
        jobs = []
        for i, piece in enumerate(pieces):
            if i % 3 == 1:
                pool.submit(placing.skip, placing.slot())
            slot = placing.slot()
            jobs.append((slot, None) if i % 5 == 4 else (slot, pool.submit(place, slot, piece, rng.random() * 2e-3)))
        try:
            for piece, (slot, job) in zip(pieces, jobs):
                placed = placing.place(slot, piece) if job is None else job.result()
                written["threads" if placed.written else "here"] += 1
                col.add(piece, 1.0, placed)  # a share read of 1: the arrays fill and grow again and again
        finally:
            placing.abort()
    return col.result(), col.counts, written


def _in_order(pieces, sel, fraction=1.0):
    col = framebatch.Collector(sel)
    for piece in pieces:
        col.add(piece, fraction)
    return col.result(), col.counts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rows_placed_by_reading_threads_are_the_rows_one_thread_writes(seed):
    """Pieces of the reference recording (all its channels: anchors, side bytes, several ids)
    placed and written by threads finishing out of order, with every slot kind, the arrays
    growing many times: the same channels and counts as one Collector written in order. Both
    ways of writing a piece are taken (a piece that does not fit is left to the reading thread)."""
    sel = recording.selection()
    pieces = _cut(mcap_io.read_recording(REF).frames, sel, [700, 3000, 90, 1500])
    got, counts, written = _placed_by_threads(pieces, sel, seed=seed)
    want, want_counts = _in_order(pieces, sel)
    _same_channels(got, want)
    _same_counts(counts, want_counts)
    assert written["threads"] > len(pieces) // 3 and written["here"] > 0, written


def test_arrays_grown_under_rows_written_ahead_keep_those_rows():
    """Step by step (each "thread" here places in turn): two pieces left to the reading thread
    (no arrays yet); the first one's arrays, grown, hold the third, which is written ahead; the
    fourth does not fit, so taking the second grows the arrays again, under the third's rows,
    which must come along."""
    sel = recording.selection()
    pieces = _cut(mcap_io.read_recording(REF).frames, sel, [3000, 90, 90, 8000])
    col = framebatch.Collector(sel)
    placing = framebatch.Placing(col)
    p0, p1 = placing.place(placing.slot(), pieces[0]), placing.place(placing.slot(), pieces[1])
    assert not p0.written and not p1.written  # no arrays yet
    col.add(pieces[0], 1.0, p0)  # grown for both, with room for a few more rows
    p2 = placing.place(placing.slot(), pieces[2])
    p3 = placing.place(placing.slot(), pieces[3])
    assert p2.written and not p3.written
    col.add(pieces[1], 1.0, p1)  # grows for the fourth, with the third's rows in it
    col.add(pieces[2], 1.0, p2)
    col.add(pieces[3], 1.0, p3)
    want, want_counts = _in_order(pieces[:4], sel)
    _same_channels(col.result(), want)
    _same_counts(col.counts, want_counts)


def test_a_piece_placed_and_then_taken_otherwise_leaves_every_later_row_to_the_reading_thread():
    """A thread placed (and wrote) more frames for a chunk than the reading thread then takes of
    it, and two later pieces were written after them: every row after it is off, so once the
    placing stops the reading thread writes them again itself; the channels are those of the
    pieces it took, in order."""
    sel = recording.selection()
    frames = mcap_io.read_recording(REF).frames
    pieces = _cut(frames, sel, [700, 3000, 90, 1500])[:6]
    more = _cut(frames.select(slice(0, 2500)), sel, [2500])[0]  # a chunk's worth more of every channel
    col = framebatch.Collector(sel)
    placing = framebatch.Placing(col)
    for piece in pieces[:3]:
        col.add(piece, 0.01, placing.place(placing.slot(), piece))  # arrays for a hundred times as much: every later piece fits
    ahead = [placing.place(placing.slot(), more)] + [placing.place(placing.slot(), piece) for piece in pieces[4:]]
    assert all(p.written for p in ahead)
    placing.stop()
    col.add(pieces[3], 0.01, None)
    for piece, placed in zip(pieces[4:], ahead[1:]):
        col.add(piece, 0.01, placed)
    want, want_counts = _in_order(pieces, sel, 0.01)
    _same_channels(col.result(), want)
    _same_counts(col.counts, want_counts)


def test_an_aborted_placing_lets_a_thread_waiting_for_its_turn_go():
    """A read that ends early (an error, a budget passed) may leave a chunk read ahead waiting
    for the turn of a slot that will never be taken (a message outside chunks the reading thread
    did not reach): aborting lets it go, with nothing placed or written."""
    import time
    from concurrent.futures import ThreadPoolExecutor

    sel = recording.selection()
    piece = _cut(mcap_io.read_recording(REF).frames, sel, [700])[0]
    col = framebatch.Collector(sel)
    placing = framebatch.Placing(col)
    placing.slot()  # never taken
    with ThreadPoolExecutor(1) as pool:
        job = pool.submit(placing.place, placing.slot(), piece)
        time.sleep(0.05)
        assert not job.done()  # waiting for slot 0
        placing.abort()
        assert job.result(timeout=10) is None
    assert all(c is None for c in col.cols)


def test_damaged_chunks_read_as_far_as_they_are_intact(odd, tmp_path):
    """A byte flipped inside a chunk's compressed data, the file cut inside a chunk: the same
    warnings and frames by channel as the whole read (which the bounds tests hold to the old
    reader's)."""
    data = bytearray(odd.read_bytes())
    chunks = []
    off = 8
    while off + 9 <= len(data):
        op, n = data[off], int.from_bytes(data[off + 1:off + 9], "little")
        if op == 0x06:
            chunks.append(off)
        off += 9 + n
    flipped = bytearray(data)
    flipped[chunks[2] + 200] ^= 0x40
    for name, body in (("flipped", flipped), ("cut", data[:chunks[5] + 3000])):
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(bytes(body))
        got = mcap_io.read_channels(p, recording.selection())
        whole = mcap_io.read_recording(p)
        channels, counts = framebatch.channels_of(whole.frames, recording.selection())
        assert got.warnings == whole.warnings and got.warnings, name
        for ch in channels:
            _same_frames(got.channels[ch], channels[ch])
        _same_counts(got.counts, counts)


def _materialised(run) -> dict:
    out = {"sample_index": np.asarray(run.sample_index), "y_s": np.asarray(run.y_s), "y_c": np.asarray(run.y_c),
           "t_ns": np.asarray(run.t_ns), "latency": np.asarray(run.latency_ns).astype(np.int64)}
    if run.truth is not None:
        out |= {"truth." + f: np.asarray(getattr(run.truth, f)) for f in ("sample_index", "theta_rad", "omega_rad_s")}
    for n, s in run.estimates.items():
        out |= {f"{n}.{f}": np.asarray(getattr(s, f)) for f in ("sample_index", "theta_rad", "omega_rad_s", "status")}
    return out


def test_decoding_the_channels_is_decoding_the_whole_frames():
    rec, run = recording.load(REF)
    whole = mcap_io.read_recording(REF)
    frames_run = recording.decode(recording.Recording(whole.path, whole.frames, whole.metadata, whole.attachments, list(whole.warnings),
                                                      whole.complete))
    a, b = _materialised(run), _materialised(frames_run)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    assert run.frame_stats == frames_run.frame_stats and run.truth_source == frames_run.truth_source
    assert isinstance(run.sample_index, model.Arange) and run.estimates["type3"].sample_index is run.sample_index  # shared, not copied


def test_lazy_columns_slice_as_their_arrays():
    _, run = recording.load(REF)
    rng = np.random.default_rng(5)
    cols = {"index": run.sample_index, "y_s": run.y_s, "y_c": run.y_c, "t": run.t_ns, "truth": run.truth.theta_rad,
            "omega": run.truth.omega_rad_s, "theta_hat": run.estimates["atan"].theta_rad, "status": run.estimates["type2"].status}
    for name, col in cols.items():
        assert isinstance(col, model.Column), name
        whole = np.asarray(col)
        n = whole.size
        for _ in range(40):
            a, b = sorted(rng.integers(0, n + 1, 2))
            assert np.array_equal(col[a:b], whole[a:b]), name
        k = rng.integers(-n, n, 500)
        assert np.array_equal(col[k], whole[k]) and np.array_equal(col[::7], whole[::7]) and col[n - 1] == whole[-1], name
        mask = rng.random(n) < 0.1
        assert np.array_equal(col[mask], whole[mask]), name
        assert np.array_equal(col - 3, whole - 3) and float(col.max()) == float(whole.max())  # as an array where one is needed


def _status_stream(rng, n=4000):
    """ENVELOPE frames with drops, duplicates, swaps and corrupt ones, the simulator's STATUS page 0
    every 25 frames (its count of frames sent), its page 2 (lost) every 40 and the board's page 0
    every 60, and a START: as a recording holds them."""
    sim_status, board_status = wire.frame_id(wire.status_name("SIM")), wire.frame_id(wire.status_name("BOARD"))
    t, j, frames = 5_000_000_000, 0, [Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 4_999_000_000)]
    sent = 0
    while j < n:
        r = rng.random()
        t += 200_000
        data = wire.envelope_payload(2 * j, (2000, 2001), (3000, 3001))
        if r < 0.01:
            j += int(rng.integers(1, 300))  # a gap, sometimes past the counter's 256
            continue
        if r < 0.02:
            frames.append(Frame(0x100, data, False, t))  # a duplicate
        if r < 0.03 and j + 1 < n:
            frames += [Frame(0x100, wire.envelope_payload(2 * (j + 1), (1, 2), (3, 4)), False, t), Frame(0x100, data, False, t + 1)]
            j += 2
            continue
        if r < 0.04:
            data = bytes([data[0] ^ 1]) + data[1:]  # corrupt
        frames.append(Frame(0x100, data, False, t))
        j += 1
        sent = max(sent, j)
        if j % 25 == 0:
            frames.append(Frame(sim_status, wire.status_payloads("SIM", {"StFramesSent": sent})[0], False, t + 10))
        if j % 40 == 0:  # its loss page, and the board's count (more than the simulator's now and then)
            frames.append(Frame(sim_status, wire.status_payloads("SIM", {"StFramesLost": int(rng.integers(0, 9))})[2], False, t + 11))
        if j % 60 == 0:
            frames.append(Frame(board_status, wire.status_payloads("BOARD", {"StFramesSent": sent + int(rng.integers(-3, 4))})[0], False, t + 12))
    fl = [(framebatch.FLAG_FD if f.fd else 0) for f in frames]
    return framebatch.unpack(framebatch.pack([f.t_ns for f in frames], [f.frame_id for f in frames], fl, [f.data for f in frames]))


@pytest.mark.parametrize("seed", range(6))
def test_spans_between_status_frames_equal_splitting_at_each(seed, monkeypatch):
    """The sequence check offers the ENVELOPE frames between the senders' STATUS a span at a time
    and applies the STATUS after it when the span was all in order; splitting at every STATUS
    (the span never taken whole) gives the same frames and counts, anomalies and all."""
    frames = _status_stream(np.random.default_rng(seed))
    fast = recording.envelope_sequence(frames, 10_000.0, None)
    monkeypatch.setattr(recording, "SPAN", 37)  # spans short and cut anywhere
    short = recording.envelope_sequence(frames, 10_000.0, None)
    monkeypatch.setattr(recording, "_quiet", lambda seq: False)  # never a span over a STATUS
    exact = recording.envelope_sequence(frames, 10_000.0, None)
    for got in (fast, short):
        assert got.counts == exact.counts and got.runs == exact.runs
        assert np.array_equal(np.asarray(got.position), np.asarray(exact.position))
        assert np.array_equal(np.asarray(got.frame), np.asarray(exact.frame))
    assert exact.counts["lost"] > 0 and exact.counts["corrupt"] > 0 and exact.counts["duplicated"] > 0


def test_status_frames_of_a_stream_in_order_leave_the_counts_their_last_values_leave(monkeypatch):
    """A stream all in order, its senders' STATUS taken together (the quiet path): the last count
    of each node's pages is what they leave, as taking them one by one leaves it. The last says
    the simulator sent 5 frames more than arrived and lost 2, the board's 9 more: 9 lost."""
    sim, board = wire.frame_id(wire.status_name("SIM")), wire.frame_id(wire.status_name("BOARD"))
    frames = [Frame(wire.frame_id(wire.CONTROL), wire.control_payload("START"), False, 4_999_000_000)]
    n, t = 2000, 5_000_000_000
    for j in range(n):
        frames.append(Frame(0x100, wire.envelope_payload(2 * j, (2000, 2001), (3000, 3001)), False, t + 200_000 * j))
        if j % 25 == 24:
            frames.append(Frame(sim, wire.status_payloads("SIM", {"StFramesSent": j + 1})[0], False, t + 200_000 * j + 10))
            frames.append(Frame(board, wire.status_payloads("BOARD", {"StFramesSent": j + 1})[0], False, t + 200_000 * j + 11))
        if j % 100 == 99:
            frames.append(Frame(sim, wire.status_payloads("SIM", {"StFramesLost": j // 100})[2], False, t + 200_000 * j + 12))
    end = t + 200_000 * n
    frames += [Frame(sim, wire.status_payloads("SIM", {"StFramesSent": n + 5})[0], False, end),
               Frame(sim, wire.status_payloads("SIM", {"StFramesLost": 2})[2], False, end + 1),
               Frame(board, wire.status_payloads("BOARD", {"StFramesSent": n + 9})[0], False, end + 2)]
    fl = [(framebatch.FLAG_FD if f.fd else 0) for f in frames]
    packed = framebatch.unpack(framebatch.pack([f.t_ns for f in frames], [f.frame_id for f in frames], fl, [f.data for f in frames]))
    quiet = recording.envelope_sequence(packed, 10_000.0, None)
    monkeypatch.setattr(recording, "_quiet", lambda seq: False)
    exact = recording.envelope_sequence(packed, 10_000.0, None)
    assert quiet.counts == exact.counts and exact.counts["lost"] == 9 and exact.counts["processed"] == n


@pytest.fixture
def forced_long(monkeypatch):
    """The long-run code on a 20 000-sample run: blocks of ~1 000 samples."""
    monkeypatch.setattr(report, "SMALL", 1000)
    monkeypatch.setattr(report, "SCAN_BLOCK", 1024)
    monkeypatch.setattr(replay, "REPLAY_BLOCK", 1500)


def _close(a, b, rel, path=""):
    """Equal dicts of numbers: floats to ``rel``, everything else exactly."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], rel, f"{path}.{k}")
    elif isinstance(a, float) and not (math.isnan(a) and math.isnan(b)):
        assert b == pytest.approx(a, rel=rel, abs=1e-300), path
    else:
        assert a == b, path


def test_the_long_run_scan_is_the_whole_array_report(forced_long, monkeypatch):
    """Table 2, Table 4 (with a commanded speed too), the pairs and the noise bands of the scan
    against the whole arrays. Tolerance 1e-12 relative for the moments: Chan's merge of block
    means and squared deviations against numpy's pairwise sum, both exact to a few ulps of the
    sum (rel. ~1e-16 times the number of blocks); 1e-9 for the noise bands: the Welch segments
    summed in another order and without removing the whole series' mean first (each segment's own
    is removed, as scipy does). Peaks, settling times and counts exactly."""
    _, run = recording.load(REF)
    w = metrics.Window(start_s=0.3)
    monkeypatch.setattr(report, "SMALL", 10**9)
    whole = report.summary(run, w, 6.0)
    monkeypatch.setattr(report, "SMALL", 1000)
    run.__dict__.pop("_report_scans", None)
    scan = report.summary(run, w, 6.0)
    assert report._scan_names(run) == ("type2", "type3", "atan")
    for key in ("metrics",):
        _close(whole[key], scan[key], 1e-12)
    for name, m in whole["metrics"].items():  # exactly what needs no rounding
        for k in ("pos_peak", "vel_peak", "settling_pos_s", "settling_vel_s", "samples"):
            assert scan["metrics"][name][k] == m[k] or (math.isnan(m[k]) and math.isnan(scan["metrics"][name][k])), (name, k)
    _close(whole["without_truth"]["velocity"], scan["without_truth"]["velocity"], 1e-12)
    _close(whole["without_truth"]["pairs"], scan["without_truth"]["pairs"], 1e-12)
    _close(whole["without_truth"]["noise_bands"], scan["without_truth"]["noise_bands"], 1e-9)
    assert whole["latency"] == scan["latency"] and whole["frame_stats"] == scan["frame_stats"]


def test_the_scan_s_figures_are_the_whole_arrays(forced_long, tmp_path):
    """The envelopes are the whole arrays' min and max per column exactly; the histograms are the
    whole arrays' to within the fine bins' split (each of the figure's 100 bins covers >= 80 fine
    ones, so an edge moves a bin's count by < 1/40 of it, and by less where the density is smooth);
    the figures are written."""
    _, run = recording.load(REF)
    w = run_window = metrics.Window(start_s=0.3)
    data = report._figure_data(run, w)
    fs, t0 = run.sample_rate_hz, report.first_sample(run)
    for name, stream in run.estimates.items():
        k, th, om, th_hat, om_hat = report.aligned(run, stream)
        pe, ve = metrics.errors(th, om, th_hat, om_hat)
        t = (k - t0) / fs
        for got, y in zip(data["errors"][name], (pe, ve)):
            tt, lo, hi = report.minmax_envelope(t, y)
            assert np.array_equal(got[0], tt) and np.array_equal(got[1], lo) and np.array_equal(got[2], hi), name
            assert got[3] == float(np.abs(y[t >= w.start_s]).max())
        for got, y in zip(data["estimates"][name], (th_hat, om_hat)):
            assert np.array_equal(got[1], report.minmax_envelope(t, y)[1]) and np.array_equal(got[2], report.minmax_envelope(t, y)[2])
        for (dens, edges), y in zip(data["histograms"][name], (pe, ve)):
            ref, ref_edges = np.histogram(y[t >= w.start_s], bins=100, density=True)
            assert np.allclose(edges, ref_edges, rtol=0, atol=1e-15 * np.abs(ref_edges).max())
            width = edges[1] - edges[0]
            assert np.abs(dens - ref).sum() * width < 0.05  # of a total probability of 1
    paths = report.figures(run, tmp_path, run_window)
    assert set(paths) == {"errors", "estimates", "histograms", "spectra"} and all(Path(p).stat().st_size > 10_000 for p in paths.values())


def test_the_compiled_wrap_is_numpy_s_bit_for_bit():
    """hil.core.metrics.wrap_pi of a difference against the report's compiled form, on random
    values of every scale and sign, exact multiples of 2 pi and their neighbours (where the float
    quotient rounds to the next whole number), zeros of both signs, and the non-finite."""
    rng = np.random.default_rng(11)
    y = 2 * math.pi
    k = rng.integers(-10**7, 10**7, 200_000).astype(float)
    cases = [rng.uniform(-s, s, 200_000) for s in (1e-3, 3.0, 7.0, 13.0, 1e3, 1e6, 4e8, 1e9)]
    cases += [k * y, np.nextafter(k * y, np.inf), np.nextafter(k * y, -np.inf), np.abs(k) * y, np.nextafter(np.abs(k) * y, 0.0),
              np.array([0.0, -0.0, y, -y, 2 * y, -2 * y, np.nextafter(y, 0), np.nextafter(-y, 0), 1e-320, -1e-320]),
              np.array([np.nan, 1.0]), np.array([np.inf, -1.0])]
    with np.errstate(invalid="ignore"):
        for x in cases:
            for b in (np.zeros_like(x), rng.uniform(-math.pi, math.pi, x.size)):  # d = x - b as numpy makes it
                # pi - d is what is reduced: these are the neighbours of multiples of 2 pi for b = 0 and pi - x = k 2pi
                for a in (x, math.pi - x):
                    ours, theirs = report._wrapped_difference(a, b), metrics.wrap_pi(a - b)
                    same = (ours == theirs) | (np.isnan(ours) & np.isnan(theirs))
                    assert same.all() and np.array_equal(np.signbit(ours), np.signbit(theirs))


def test_the_compiled_block_statistics_are_numpy_s():
    """The scan's compiled passes against the numpy they replace: the fine histogram's counts
    exactly (numpy's truncation, clip and count, values on bin edges included), the squared
    deviations to 1e-12 (four partial sums against numpy's pairwise order; both a few ulps of
    the sum), for lengths that are and are not a multiple of the four."""
    rng = np.random.default_rng(5)
    x = rng.normal(0, 1, 40_003)
    lo, scale = float(x.min()), (1 << 10) / (float(x.max()) - float(x.min()))
    x[:5] = lo + np.arange(5) / scale  # on the edges
    counts = np.zeros(1 << 10, np.int64)
    kernels.histogram_add(x, lo, scale, counts)
    i = np.clip(((x - lo) * scale).astype(np.intp), 0, (1 << 10) - 1)
    assert np.array_equal(counts, np.bincount(i, minlength=1 << 10))
    for y in (x, x[:40_000], x[:3]):
        m = float(np.mean(y))
        assert kernels.squared_deviations(y, m) == pytest.approx(float(np.sum((y - m) ** 2)), rel=1e-12)


def _replay_numbers(res) -> dict:
    return {"identical": res.identical, "compared": res.compared_frames, "metrics": res.metrics, "path": res.path}


def test_the_block_replay_is_the_batch_demodulation_bit_for_bit(forced_long, monkeypatch):
    """keep=True (the estimates held) against offline.demodulate_all on the whole arrays: the same
    floats; keep=False in one process and in two (forked): the same flags and metrics, which are
    the held estimates' compare() to 1e-12 (the moments' merge, as the scan)."""
    rec, run = recording.load(REF)
    scn = rec.scenario()
    held = replay.offline(rec, run)
    ref = offline.demodulate_all(scn, dataclasses.replace(run, y_s=np.asarray(run.y_s), y_c=np.asarray(run.y_c)))
    for name, e in ref.items():
        s = held.run.estimates[name]
        assert np.array_equal(s.theta_rad, e.theta_rad) and np.array_equal(s.omega_rad_s, e.omega_rad_s) and np.array_equal(s.status, e.flags)
    assert held.identical == {"type2": True, "type3": True, "atan": True} and held.path == "batch"
    w = scn.window
    monkeypatch.setattr(replay, "WORKERS", 1)
    one = replay.offline(rec, run, keep=False, window=w)
    monkeypatch.setattr(replay, "WORKERS", 2)
    two = replay.offline(rec, run, keep=False, window=w)
    assert _replay_numbers(one) == _replay_numbers(two) and one.run.estimates == {}
    assert one.identical == held.identical and one.compared_frames == held.compared_frames
    monkeypatch.setattr(report, "SMALL", 10**9)
    _close(report.compare(held.run, w), one.metrics, 1e-12)
    rows = replay.ab_table(run, one, w)
    assert all(r["identical"] for r in rows.values()) and rows["type3"]["replayed"] == one.metrics["type3"]


def _type3_one_count_off(byte: int, s0: str, s1: str, field: str) -> dict:
    """Replay the reference with the recorded type III stream (ESTIMATE_1) one count off in one
    frame's 32-bit signal at ``byte`` (``s0``/``s1`` the signal pair, ``field`` its Stream field)."""
    rec, run = recording.load(REF)
    rows = rec.channels["ESTIMATE_1"].data.copy()
    raw = rows[4321, byte:byte + 4].view("<i4")
    raw += 1
    bad = recording._pairs(rows, wire.estimate_name(1), s0, s1)
    run.estimates["type3"] = dataclasses.replace(run.estimates["type3"], **{field: bad})
    return replay.offline(rec, run, keep=False, window=rec.scenario().window).identical


def test_a_changed_estimate_is_not_identical(forced_long, monkeypatch):
    """The raw comparison sees one LSB: a recorded angle one count off in one frame."""
    assert _type3_one_count_off(4, "EstPosition0", "EstPosition1", "theta_rad") == {"type2": True, "type3": False, "atan": True}


def test_a_changed_acceleration_is_not_identical(forced_long):
    """The recorded accelerations are compared too: one count off in one frame's EstAcceleration1
    (bits 192..223), positions and velocities untouched."""
    rec, run = recording.load(REF)
    assert all(s.alpha_rad_s2 is not None for n, s in run.estimates.items())
    assert replay.offline(rec, run, keep=False, window=rec.scenario().window).identical == {"type2": True, "type3": True, "atan": True}
    got = _type3_one_count_off(24, "EstAcceleration0", "EstAcceleration1", "alpha_rad_s2")
    assert got == {"type2": True, "type3": False, "atan": True}


def test_progress_is_reported_as_the_file_and_the_blocks_go(forced_long, tmp_path):
    calls = {"read": [], "report": [], "replay": []}
    rec, run = recording.load(REF, progress=lambda d, t: calls["read"].append((d, t)))
    report.write(run, tmp_path, rec.scenario().window, progress=lambda d, t: calls["report"].append((d, t)))
    replay.offline(rec, run, keep=False, window=rec.scenario().window, progress=lambda d, t: calls["replay"].append((d, t)))
    for name, c in calls.items():
        done = [d for d, _ in c]
        assert c and done == sorted(done) and c[-1][0] == c[-1][1], name
    assert calls["read"][-1] == (REF.stat().st_size, REF.stat().st_size) and len(calls["read"]) > 10


def test_a_selection_over_the_budget_is_refused_or_dropped(monkeypatch):
    sel = recording.selection()
    need = mcap_io.read_channels(REF, sel)
    held = sum(getattr(f, c).nbytes for f in need.channels.values() for c in ("t_ns", "flags", "length", "data", "before")
               if getattr(f, c) is not None)
    # two thirds of what the channels hold: less than they need, more than one chunk decompressed
    # (hil-3's 32-byte ESTIMATE frames make a chunk of the reference ~0.58 of the channels)
    budget = held * 2 // 3
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: budget)
    with pytest.raises(Exception) as e:
        mcap_io.read_channels(REF, sel)
    assert "memory budget" in str(e.value) and "\n" not in str(e.value)
    got = mcap_io.read_channels(REF, sel, over_budget="drop")
    assert got.channels is None and got.over_budget > budget
    _same_counts(got.counts, need.counts)  # every frame still counted


def test_a_frames_batch_unpacks_as_before_and_refuses_what_it_did():
    rng = np.random.default_rng(2)
    n = 300
    length = rng.integers(0, 65, n)
    payloads = [bytes(rng.integers(0, 256, int(k), dtype=np.uint8)) for k in length]
    buf = framebatch.pack(rng.integers(0, 2**62, n), rng.integers(0, 2**29, n), rng.integers(0, 16, n), payloads)
    t, ids, fl, ln, flat = framebatch.unpack_columns(memoryview(buf))
    assert np.array_equal(ln, length) and bytes(flat) == b"".join(payloads)
    for bad, says in ((buf[:11], "bad magic"), (b"HILX" + buf[4:], "bad magic"), (buf[:4] + b"\x02" + buf[5:], "version"),
                      (buf[:8] + struct.pack("<I", 2**32 - 1) + buf[12:], "needs at least"), (buf[:-1], "do not match")):
        with pytest.raises(framebatch.BatchError, match=says):
            framebatch.unpack_columns(bad)


def test_the_crc_check_of_every_row_is_the_one_the_reader_uses():
    """The ENVELOPE validity the reader computes a span at a time is e2e.valid_rows over all rows."""
    rec, _ = recording.load(REF)
    env = rec.channels[wire.ENVELOPE]
    whole = e2e.valid_rows(env.data[:, :8], env.length, wire.envelope_data_id()) & ((env.flags & framebatch.FLAG_FD) == 0)
    seq = recording.envelope_sequence(rec.channels, 10_000.0, None)
    assert seq.counts["corrupt"] == int(np.count_nonzero(~whole)) == 0 and seq.counts["processed"] == len(env)


def test_a_read_without_the_accelerations_decodes_the_rest_the_same():
    """``accelerations=False`` (what hil report reads): the ESTIMATE rows end before the
    accelerations (20 bytes, not 28), the streams have none, and every other column of the run
    is the full read's exactly."""
    rec_all, full = recording.load(REF)
    rec, part = recording.load(REF, accelerations=False)
    for k in range(3):
        assert rec.channels[wire.estimate_name(k)].data.shape[1] == 20
        assert rec_all.channels[wire.estimate_name(k)].data.shape[1] == 28
    assert part.estimates.keys() == full.estimates.keys()
    for name, s in full.estimates.items():
        p = part.estimates[name]
        assert s.alpha_rad_s2 is not None and p.alpha_rad_s2 is None
        for col in ("sample_index", "theta_rad", "omega_rad_s", "status"):
            assert np.array_equal(np.asarray(getattr(p, col)), np.asarray(getattr(s, col))), (name, col)
    assert np.array_equal(np.asarray(part.y_s), np.asarray(full.y_s)) and part.frame_stats == full.frame_stats


def test_a_read_without_the_status_holds_the_estimates_alone_and_decodes_them_the_same():
    """``status=False`` (what hil report and hil replay read): the ESTIMATE rows start at the
    estimates (16 bytes without the accelerations, 24 with), the counters are held apart until
    decoding and let go after it, the streams have no status, and every other column is the full
    read's exactly; ``latency=False`` holds no receive times of them."""
    rec_all, full = recording.load(REF)
    raw = recording.read(REF, status=False)
    for k in range(3):
        name = wire.estimate_name(k)
        whole = rec_all.channels[name].data
        assert np.array_equal(raw.channels[name].data, whole[:, 4:28]) and np.array_equal(raw.channels[name].side, whole[:, :2])
    for accelerations, width in ((False, 16), (True, 24)):
        rec, part = recording.load(REF, accelerations=accelerations, status=False)
        assert part.estimates.keys() == full.estimates.keys()
        for k in range(3):
            c = rec.channels[wire.estimate_name(k)]
            assert c.data.shape[1] == width and c.side is None and c.t_ns is None
        for name, s in full.estimates.items():
            p = part.estimates[name]
            assert p.status is None and (p.alpha_rad_s2 is not None) == accelerations
            for col in ("sample_index", "theta_rad", "omega_rad_s") + (("alpha_rad_s2",) if accelerations else ()):
                assert np.array_equal(np.asarray(getattr(p, col)), np.asarray(getattr(s, col))), (name, col)
        assert np.array_equal(np.asarray(part.y_s), np.asarray(full.y_s)) and part.frame_stats == full.frame_stats
        assert np.array_equal(part.latency_ns, full.latency_ns)
    # and without the receive times (what hil replay reads): no latency, the estimates the same
    rec, bare = recording.load(REF, status=False, latency=False)
    assert bare.latency_ns is None and full.latency_ns is not None
    assert all(rec.channels[wire.estimate_name(k)].t_ns is None for k in range(3))
    assert recording.read(REF, status=False, latency=False).channels[wire.estimate_name(0)].t_ns is None
    for name, s in full.estimates.items():
        assert np.array_equal(np.asarray(bare.estimates[name].alpha_rad_s2), np.asarray(s.alpha_rad_s2)), name


def test_a_channel_s_rows_from_a_later_byte_and_its_side_bytes_are_the_payload_s():
    """A channel read with ``skip`` and ``side`` (the compiled scatter): each row is the payload
    from byte ``skip`` to ``keep``, each side row its first ``side`` bytes, both zero padded where
    the payload is shorter (down to none: an empty frame's rows are zeros)."""
    rng = np.random.default_rng(2)
    n = 500
    lengths = rng.integers(0, 33, n).astype(np.uint8)
    lengths[:3] = (0, 1, 3)  # shorter than the side, than the skip
    data = np.zeros((n, 64), np.uint8)
    for i, m in enumerate(lengths):
        data[i, :m] = rng.integers(0, 256, m)
    frames = framebatch.Frames(np.arange(n, dtype=np.int64) * 1000, np.full(n, 0x200, np.uint32), np.full(n, framebatch.FLAG_FD, np.uint8),
                               lengths, data)
    sel = framebatch.Selection((framebatch.Channel("E", (0x200,), 32, meta=False, keep=20, skip=4, side=2),))
    got = framebatch.channels_of(frames, sel)[0]["E"]
    assert np.array_equal(got.data, data[:, 4:20]) and np.array_equal(got.side, data[:, :2])
    plain = framebatch.channels_of(frames, framebatch.Selection((framebatch.Channel("E", (0x200,), 32, meta=False, keep=20),)))[0]["E"]
    assert np.array_equal(plain.data, data[:, :20]) and plain.side is None
    for bad in ({"keep": 20, "skip": 2, "side": 3}, {"skip": 4}, {"keep": 4, "skip": 4}):
        with pytest.raises(ValueError, match="side <= skip < keep"):
            framebatch.Selection((framebatch.Channel("E", (0x200,), 32, **bad),))


def _side_read(side_bytes: np.ndarray, chunk_sizes) -> framebatch.Frames:
    """Frames whose first payload bytes are ``side_bytes``, read with them as a channel's side
    (skip 4) through a Collector a chunk at a time, as a file's chunks are."""
    n, width = side_bytes.shape
    data = np.zeros((n, 64), np.uint8)
    data[:, :width] = side_bytes
    data[:, width:8] = 0xA5
    frames = framebatch.Frames(np.arange(n, dtype=np.int64) * 1000, np.full(n, 0x200, np.uint32), np.full(n, framebatch.FLAG_FD, np.uint8),
                               np.full(n, 8, np.uint8), data)
    sel = framebatch.Selection((framebatch.Channel("E", (0x200,), 8, keep=8, skip=4, side=width),))
    col, a = framebatch.Collector(sel), 0
    for m in chunk_sizes:
        part = frames.select(slice(a, a + m))
        raw, at, k = framebatch.batch_spans(framebatch.pack_arrays(part.t_ns, part.id, part.flags, part.length, part.data))
        col.add(framebatch.gather(raw, at, k, sel), (a + m) / n)
        a += m
    assert a == n
    got = col.result()["E"]
    assert np.array_equal(got.data, data[:, 4:8])
    return got


def _le(values: np.ndarray, width: int) -> np.ndarray:
    return (values[:, None] >> (8 * np.arange(width))).astype(np.uint8)


@pytest.mark.parametrize("chunks", [(1000,), (1, 1, 998), (1, 999), (300, 300, 400)])
def test_side_bytes_that_step_evenly_are_held_as_steps_and_give_the_same_bytes(chunks):
    """A counter that steps by 2 through every frame, across chunks and through its 16-bit wrap,
    is held as three numbers (framebatch.Steps); its rows and values are the bytes read, chunk
    sizes of one frame included (the step is learnt across chunks)."""
    v = (np.arange(1000, dtype=np.int64) * 2 + 64_900) % 65_536
    got = _side_read(_le(v, 2), chunks)
    assert isinstance(got.side, framebatch.Steps)
    assert (got.side.first, got.side.step, len(got.side)) == (64_900, 2, 1000)
    assert np.array_equal(got.side.rows(), _le(v, 2)) and np.array_equal(got.side.values(), v)
    assert np.array_equal(np.asarray(got.side), _le(v, 2)) and np.array_equal(got.select(slice(5, 9)).side, _le(v, 2)[5:9])
    down = _side_read(_le((70_000 - 3 * np.arange(1000, dtype=np.int64)) % 65_536, 2), chunks).side  # a step down, wrapped
    assert isinstance(down, framebatch.Steps) and down.step == -3


@pytest.mark.parametrize("where", [0, 1, 299, 300, 301, 599, 999])
def test_side_bytes_that_skip_once_are_held_as_the_bytes(where):
    """One frame's counter off the steps (at the first frame, at a chunk's first or last, in the
    middle, at the end): the side is the bytes read, the steps before it written out as bytes."""
    v = (np.arange(1000, dtype=np.int64) * 2 + 64_900) % 65_536
    v[where] = (v[where] + 7) % 65_536
    got = _side_read(_le(v, 2), (300, 300, 400))
    assert isinstance(got.side, np.ndarray) and np.array_equal(got.side, _le(v, 2))


def test_side_bytes_that_jump_between_two_chunks_are_held_as_the_bytes():
    """Each chunk steps evenly in itself, but the second starts off the first's steps: only the
    step across the chunks' boundary shows it."""
    v = (np.arange(600, dtype=np.int64) * 2) % 65_536
    v[300:] += 7
    got = _side_read(_le(v, 2), (300, 300))
    assert isinstance(got.side, np.ndarray) and np.array_equal(got.side, _le(v, 2))


@pytest.mark.parametrize("steps", [(65_530, 2, 100), (65_530, 4, 100), (65_528, 2, 100), (65_530, 2, 99), (65_530, 2, 1), (65_530, -2, 100)])
def test_an_estimate_counter_held_as_steps_gives_the_sample_indices_its_bytes_give(steps):
    """reader._estimate_index of a counter held as steps is its values' every time: the
    envelope's own index columns where the steps are every envelope frame's in turn, the
    unwrapped counter where the step, the first value or the number of frames differ."""
    first, step, n = steps
    k0 = model.Stepped(65_530 + 65_536, 100, 2)
    idx = model.Arange(k0.start, 200)
    side = framebatch.Steps(first, step, n, 2)
    got, want = recording._estimate_index(side, k0.start, k0, idx), recording._estimate_index(side.values(), k0.start, k0, idx)
    assert (got[0] is k0) == (want[0] is k0) and (got[0] is k0) == (steps in ((65_530, 2, 100),))
    for g, w in zip(got, want):
        assert np.array_equal(np.asarray(g), np.asarray(w))


def test_side_bytes_of_a_width_steps_cannot_hold_are_the_bytes():
    v = np.arange(500, dtype=np.int64) * 5
    got = _side_read(_le(v, 3), (250, 250))
    assert isinstance(got.side, np.ndarray) and np.array_equal(got.side, _le(v, 3))
    one = _side_read(_le(v, 1) & 0xFF, (100, 400)).side  # one byte wraps at 256 and still steps by 5
    assert isinstance(one, framebatch.Steps) and np.array_equal(one.rows(), _le(v, 1))


def test_a_read_without_the_status_unwraps_a_counter_that_skips_as_the_full_read_does(tmp_path):
    """ESTIMATE_0 with a frame lost in the middle and one sent twice: read without the status
    (its counters held apart, then as bytes, not steps) the stream's sample indices and values
    are the full read's."""
    rec = recording.read(REF)
    frames = rec.frames
    est0 = np.flatnonzero(frames.id == wire.frame_id(wire.estimate_name(0)))
    drop, twice = est0[len(est0) // 3], est0[2 * len(est0) // 3]
    keep = np.ones(len(frames), bool)
    keep[drop] = False
    order = np.sort(np.concatenate([np.flatnonzero(keep), [twice]]))
    path = tmp_path / "skips.mcap"
    with mcap_io.Recorder(path, rec.metadata, {k: ("text/plain", v) for k, v in rec.attachments.items()}, decoded="none") as out:
        out.write_batch([frames.frame(int(k)) for k in order])
    _, full = recording.load(path)
    raw = recording.read(path, status=False)
    assert isinstance(raw.channels[wire.estimate_name(0)].side, np.ndarray)
    assert isinstance(raw.channels[wire.estimate_name(1)].side, framebatch.Steps)
    _, part = recording.load(path, status=False)
    for name, s in full.estimates.items():
        for col in ("sample_index", "theta_rad", "omega_rad_s", "alpha_rad_s2"):
            assert np.array_equal(np.asarray(getattr(part.estimates[name], col)), np.asarray(getattr(s, col))), (name, col)


def test_the_compiled_counter_steps_are_the_wrapped_differences():
    """kernels.counter_steps_all against numpy's wrapped differences: through the 16-bit wrap,
    with one frame missing, one repeated, and for one counter or none (vacuously true)."""
    c = (np.arange(40_000, dtype=np.int64) * 2 + 65_000) % 65_536
    for x, want in ((c, True), (np.delete(c, 1234), False), (np.insert(c, 99, c[99]), False), (c[:1], True), (c[:0], True)):
        d = ((np.diff(x) + (1 << 15)) % (1 << 16)) - (1 << 15)
        assert bool(np.all(d == 2)) == want
        assert kernels.counter_steps_all(x.astype(np.uint16), 2, 16) == want


@pytest.mark.parametrize("n", [256, 4096, 1 << 16])
def test_the_spectra_s_half_length_transform_is_numpy_s_real_one(n):
    """The report's Welch segments are transformed as n/2 complex values (scipy, in place) and
    split into the real transform's power by kernels.real_power_add: numpy's rfft power to
    1e-12 of the largest bin (both are exact to rounding, ~1e-16), on noise with an offset (bin
    0), tones at bins 1, n/4 and n/2 (the split's edges and its middle), and added twice (the
    kernel adds)."""
    import scipy.fft

    rng = np.random.default_rng(n)
    k = np.arange(n)
    x = rng.standard_normal(n) + 2.0 + np.cos(2 * np.pi * k / n) + 3 * np.sin(2 * np.pi * k / 4 + 0.3) + np.cos(np.pi * k)
    twiddle = np.exp(-2j * np.pi * np.arange(n // 4 + 1) / n)
    total = np.zeros(n // 2 + 1)
    for _ in range(2):
        kernels.real_power_add(scipy.fft.fft(x.copy().view(np.complex128), overwrite_x=True), twiddle, total)
    ref = 2 * np.abs(np.fft.rfft(x)) ** 2
    assert np.max(np.abs(total - ref)) <= 1e-12 * ref.max()
    assert ref[[0, 1, n // 4, n // 2]].min() > 1e-3 * ref.max()  # the bins the split treats apart all carry power here


def test_the_recorded_scan_runs_while_the_forked_replay_worker_does(forced_long, monkeypatch):
    """``hil replay --offline`` scans the recorded estimates in the parent while the forked worker
    demodulates its (larger) group: ``meanwhile`` runs once, in the forked path, and ab_table
    then reads that scan (no second one) and gives the same rows as without it."""
    rec, run = recording.load(REF)
    w = rec.scenario().window
    monkeypatch.setattr(replay, "WORKERS", 2)
    plain = replay.ab_table(run, replay.offline(rec, run, keep=False, window=w), w)
    _, run = recording.load(REF)
    calls, scans = [], []
    real = report.Scan

    def counted(*a, **k):
        scans.append(1)
        return real(*a, **k)
    monkeypatch.setattr(report, "Scan", counted)
    res = replay.offline(rec, run, keep=False, window=w, meanwhile=lambda: calls.append(replay.recorded_scan(run, w)))
    assert calls == [None] and len(scans) == 1 and res.path == "batch"
    assert replay.ab_table(run, res, w) == plain and len(scans) == 1


@pytest.mark.parametrize("case", ["even", "wraps", "skips", "one", "repeats", "backwards"])
def test_the_truth_frames_index_is_the_unwrapped_counter(case):
    """reader._TruthFrames' sample index (held as steps where the counter counts up evenly) is
    the 32-bit TruthCounter unwrapped, whatever the counter does."""
    c = np.arange(1000, dtype=np.int64) * 20 + 1000
    if case == "wraps":
        c = (c + 2**32 - 10_000) % 2**32
    elif case == "skips":
        c[500:] += 20
    elif case == "one":
        c = c[:1]
    elif case == "repeats":
        c[:] = 7
    elif case == "backwards":
        c = c[::-1].copy()
    rows = np.zeros((c.size, 20), np.uint8)
    rows[:, :4] = (c[:, None] >> (8 * np.arange(4))).astype(np.uint8)
    t = recording._TruthFrames(rows)
    assert isinstance(t.index, model.Stepped) == (case in ("even", "wraps"))
    want = recording.counters.unwrap(c, 32)
    assert np.array_equal(np.asarray(t.index), want) and int(t.index[0]) == int(want[0])
    assert np.array_equal(t.samples()[0], np.concatenate([want, want + 1]))


def test_the_streamed_replay_is_the_held_one(forced_long):
    """The replay that reads the run without its estimates and then the estimates chunk by chunk
    (hil replay --offline on a long clean run) gives what the held run's replay and ab_table
    give: the same flags, samples compared and metrics, exactly (the same blocks, in the same
    order), with and without truth; and the run it read is the held one but for its estimates."""
    rec, run = recording.load(REF, status=False, latency=False)
    srec, srun = recording.load(REF, estimates="placing", latency=False)
    assert srun.estimates == {} and report.streamable(srec, srun)
    assert np.array_equal(np.asarray(srun.sample_index), np.asarray(run.sample_index)) and srun.frame_stats == run.frame_stats
    assert srun.truth_source == run.truth_source and np.array_equal(np.asarray(srun.y_s), np.asarray(run.y_s))
    scn = rec.scenario()
    w = scn.window
    held = replay.offline(rec, run, keep=False, window=w)
    rows = replay.ab_table(run, held, w)
    res, srows = replay.streamed(REF, srec, srun, scn, w)
    assert _replay_numbers(res) == {**_replay_numbers(held), "path": "streamed"} and srows == rows
    assert all(r["identical"] for r in rows.values())
    # another loop (a tuning run): not identical, and still the held replay's numbers
    tuned = rec.scenario(["demodulators.type3.omega0_rad_s=900"])
    held = replay.offline(rec, run, ["demodulators.type3.omega0_rad_s=900"], keep=False, window=w)
    res, srows = replay.streamed(REF, srec, srun, tuned, w)
    assert _replay_numbers(res) == {**_replay_numbers(held), "path": "streamed"} and srows == replay.ab_table(run, held, w)
    assert res.identical == {"type2": True, "type3": False, "atan": True}
    # no truth: Table 4 about a commanded speed
    rec, run = recording.load(REF, truth="none", status=False, latency=False)
    srec, srun = recording.load(REF, truth="none", estimates="placing", latency=False)
    held = replay.offline(rec, run, keep=False, window=w, commanded_rad_s=6.0)
    res, srows = replay.streamed(REF, srec, srun, scn, w, 6.0)
    assert srun.truth is None and _replay_numbers(res) == {**_replay_numbers(held), "path": "streamed"}
    assert srows == replay.ab_table(run, held, w, 6.0)


def _ref_again(path: Path, frames_of, **recorder) -> Path:
    """The reference recording written again, its metadata and attachments, with the frames
    ``frames_of(frames)`` makes of its frames (a list of Frame)."""
    f = mcap_io.read_recording(REF)
    attachments = {name: ("application/octet-stream", data) for name, data in f.attachments.items()}
    frames = frames_of(f.frames)
    with mcap_io.Recorder(path, f.metadata, attachments, decoded="none", **recorder) as rec:
        for a in range(0, len(frames), 1000):  # batches of 1000: a small chunk size then makes many chunks
            rec.write_batch(frames[a:a + 1000])
    return path


def _ref_without(path: Path, ids, first: int = 0) -> Path:
    """The reference recording without the frames of ``ids`` and without its first ``first`` frames."""
    def frames_of(fr):
        keep = np.flatnonzero(~np.isin(fr.id, list(ids)))
        return [fr.frame(int(k)) for k in keep[keep >= first]]
    return _ref_again(path, frames_of)


def _ref_with(path: Path, slot: int, frame: int, byte: int) -> Path:
    """The reference recording written again with one count more in a 32-bit signal at ``byte``
    of ESTIMATE_``slot``'s frame number ``frame``, in small chunks (many pieces to stream)."""
    def frames_of(fr):
        est = np.flatnonzero(fr.id == wire.frame_id(wire.estimate_name(slot)))[frame]
        frames = [fr.frame(k) for k in range(len(fr))]
        d = bytearray(frames[est].data)
        d[byte:byte + 4] = (int.from_bytes(d[byte:byte + 4], "little", signed=True) + 1).to_bytes(4, "little", signed=True)
        frames[est] = dataclasses.replace(frames[est], data=bytes(d))
        return frames
    return _ref_again(path, frames_of, chunk_size=1 << 14)


@pytest.mark.parametrize("byte", [4, 8, 24])  # EstPosition0, EstVelocity0, EstAcceleration1
def test_the_streamed_replay_sees_one_count(forced_long, tmp_path, byte):
    """The streamed replay compares angles, speeds and accelerations raw for raw: one count off
    in one frame of the recorded type III stream, read from a file written so, is not identical."""
    path = _ref_with(tmp_path / "one-off.mcap", 1, 4321, byte)
    rec, run = recording.load(path, estimates="placing", latency=False)
    assert report.streamable(rec, run)
    res, rows = replay.streamed(path, rec, run, rec.scenario(), rec.scenario().window)
    assert res.identical == {"type2": True, "type3": False, "atan": True} and rows["type3"]["identical"] is False


def test_hil_replay_of_a_recording_too_large_to_hold_streams_it(forced_long, monkeypatch, capsys):
    """hil replay --offline where the held read would pass the memory budget: the run is read
    without its estimates and replayed as they are read (path "streamed"), with the JSON the
    held replay prints; with --process, or for a run the stream cannot take, it is still the
    one-line error."""
    from hil.cli.main import main

    assert main(["replay", str(REF), "--offline", "--json"]) == 0
    held = json.loads(capsys.readouterr().out)
    def holds(**kw) -> int:  # what the read holds, as the budget counts it
        return recording.read(REF, latency=False, **kw).held_bytes()

    held_bytes, placing = holds(status=False), holds(estimates="placing")
    budget = held_bytes - 1  # the run fits, the estimates with it do not (they also hold their counters apart)
    assert placing < held_bytes / 3 and budget > 724_335  # and REF's largest chunk fits
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: budget)
    assert main(["replay", str(REF), "--offline", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got.pop("path") == "streamed" and held.pop("path") == "batch" and got == held
    assert main(["replay", str(REF), "--offline", "--process", "--json"]) == 2
    assert "memory budget" in capsys.readouterr().err
    monkeypatch.setattr(report, "streamable", lambda rec, run: False)  # a run the stream cannot take: the error it was
    assert main(["replay", str(REF), "--offline", "--json"]) == 2
    assert "memory budget" in capsys.readouterr().err


def test_a_recording_longer_than_a_held_run_may_be_is_still_decoded_and_replayed(forced_long, monkeypatch, capsys, tmp_path):
    """The memory budget's 160 bytes a sample bound a run that is simulated or replayed and held
    whole; a recording's scenario is not held to it where nothing holds its run sample by sample:
    decoding (the read has its own budget), hil replay --offline, hil report. A replay that keeps
    every estimate is still refused, with the one-line error."""
    from hil import resources
    from hil.cli.main import main

    assert main(["replay", str(REF), "--offline", "--json"]) == 0
    before = json.loads(capsys.readouterr().out)
    monkeypatch.setattr(resources, "memory_budget_bytes", lambda: 1 << 20)  # 6553 samples held; the reference has 20 000
    rec, run = recording.load(REF)
    with pytest.raises(UsageError, match="scenario.duration_s: expected at most"):
        rec.scenario()
    assert run.n_samples == 20_000 and rec.scenario(held=False).sample_rate_hz == 10_000.0
    assert main(["replay", str(REF), "--offline", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == before
    with pytest.raises(UsageError, match="scenario.duration_s: expected at most"):
        replay.offline(rec, run, keep=True)
    with pytest.raises(UsageError, match="scenario.duration_s: expected at most"):
        replay.offline(rec, run, keep=False, force_process=True)  # the live node's store holds every sample
    assert replay.offline(rec, run, keep=False).identical == before["identical"]
    assert main(["report", str(REF), "--out", str(tmp_path / "report"), "--json"]) == 0


def test_the_streamed_replay_of_a_truncated_recording_is_the_held_one(forced_long, tmp_path):
    """A recording cut short (the logger killed: no summary, the last chunk cut): both reads stop
    at the same place, and the streamed replay gives the held replay's numbers."""
    data = REF.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * 0.7)])
    rec, run = recording.load(cut, status=False, latency=False)
    assert not rec.complete and 1000 < run.n_samples < 20_000
    srec, srun = recording.load(cut, estimates="placing", latency=False)
    assert report.streamable(srec, srun) and srun.n_samples == run.n_samples
    w = rec.scenario().window
    held = replay.offline(rec, run, keep=False, window=w)
    res, rows = replay.streamed(cut, srec, srun, srec.scenario(), w)
    assert _replay_numbers(res) == {**_replay_numbers(held), "path": "streamed"} and rows == replay.ab_table(run, held, w)


def test_a_run_read_placing_is_placed_as_the_whole_read_places_it_without_truth_frames(tmp_path):
    """Without TRUTH frames a run that begins mid-stream is placed by its first ESTIMATE frame's
    counter: the read that leaves the estimates' rows out still takes it (the counts' first
    whole frame), so the run is the same. The reference recording without its TRUTH frames, the
    simulator's STATUS pages (whose frame counts would place it too) and its first 5555 frames
    (no START: it joins mid-stream, past the 8-bit counter's first wrap)."""
    path = _ref_without(tmp_path / "no-truth.mcap", [wire.frame_id(wire.TRUTH), wire.frame_id(wire.status_name("SIM"))], 5555)
    rec, run = recording.load(path)
    srec, srun = recording.load(path, estimates="placing")
    assert run.truth is None and len(rec.channels[wire.TRUTH]) == 0 and int(run.sample_index[0]) > 0
    assert srun.estimates == {} and np.array_equal(np.asarray(srun.sample_index), np.asarray(run.sample_index))
    assert srun.frame_stats == run.frame_stats


def test_the_streamed_replay_of_a_recording_without_estimates_is_the_held_one(forced_long, tmp_path):
    """A recording of the simulator alone (no ESTIMATE frames): nothing is compared or read again,
    and the replayed metrics are the held replay's."""
    path = _ref_without(tmp_path / "sim-only.mcap", [wire.frame_id(wire.estimate_name(k)) for k in range(wire.MAX_ESTIMATE_SLOTS)])
    rec, run = recording.load(path, status=False, latency=False)
    srec, srun = recording.load(path, estimates="placing", latency=False)
    assert run.estimates == {} and report.streamable(srec, srun)
    w = rec.scenario().window
    held = replay.offline(rec, run, keep=False, window=w)
    res, rows = replay.streamed(path, srec, srun, srec.scenario(), w)
    assert res.identical == {} and set(rows) == {"type2", "type3", "atan"}
    assert _replay_numbers(res) == {**_replay_numbers(held), "path": "streamed"} and rows == replay.ab_table(run, held, w)


def _jsonable(x):
    return json.loads(json.dumps(x, default=float))


def test_the_streamed_report_is_the_held_one(forced_long, tmp_path):
    """The report of a run read without its estimates, scanned as they are read again chunk by
    chunk (what hil report does with a recording too large to hold), is the held run's report:
    the summary (Tables 2 and 4, pairs, noise bands, latency, frames) equal as JSON, exactly, and
    every figure's data array for array (the same blocks in the same order, the Welch segments
    summed in the same order); with and without truth, with a commanded speed."""
    w = metrics.Window(start_s=0.3)
    for truth, cmd in (("frames", None), ("none", 6.0)):
        rec, run = recording.load(REF, truth=truth, accelerations=False, status=False)
        srec, srun = recording.load(REF, truth=truth, estimates="placing", latency=False)
        assert srun.estimates == {} and srun.latency_ns is None and report.streamable(srec, srun)
        held = report.summary(run, w, cmd)
        assert report.streamed(REF, srec, srun, w, cmd)
        got = report.summary(srun, w, cmd)
        assert _jsonable(got) == _jsonable(held) and held["latency"]["count"] == 10_000
        assert set(held["without_truth"]["noise_bands"]) == {"type2", "type3", "atan"}
        assert bool(held["metrics"]) == (truth == "frames")
        a, b = report._figure_data(run, w), report._figure_data(srun, w)
        flat_a, flat_b = [], []
        _flatten(a, flat_a)
        _flatten(b, flat_b)
        assert len(flat_a) == len(flat_b) > 30 and all(np.array_equal(x, y, equal_nan=True) for x, y in zip(flat_a, flat_b))
    paths = report.figures(srun, tmp_path, w)
    assert set(paths) == {"estimates", "spectra"} and all(Path(p).stat().st_size > 10_000 for p in paths.values())


def _flatten(x, out: list) -> None:
    """Every leaf of nested dicts, tuples and lists, in order (None and numbers as arrays)."""
    if isinstance(x, dict):
        for k in sorted(x):
            out.append(np.asarray(hash(k)))
            _flatten(x[k], out)
    elif isinstance(x, (tuple, list)):
        for v in x:
            _flatten(v, out)
    else:
        out.append(np.asarray(np.nan if x is None else x))


def _swapped_estimates(path: Path, slot: int, frame: int) -> Path:
    """The reference recording with ESTIMATE_``slot``'s frames ``frame`` and ``frame + 1`` in each
    other's place (their counters then out of turn), in small chunks."""
    def frames_of(fr):
        est = np.flatnonzero(fr.id == wire.frame_id(wire.estimate_name(slot)))[frame:frame + 2]
        frames = [fr.frame(k) for k in range(len(fr))]
        a, b = frames[est[0]], frames[est[1]]
        frames[est[0]], frames[est[1]] = dataclasses.replace(b, t_ns=a.t_ns), dataclasses.replace(a, t_ns=b.t_ns)
        return frames
    return _ref_again(path, frames_of, chunk_size=1 << 14)


def test_hil_report_of_a_recording_too_large_to_hold_streams_it(forced_long, monkeypatch, capsys, tmp_path):
    """hil report where the held read would pass the memory budget: the run is read without its
    estimates and scanned as they are read, with one note on stderr, and prints and writes what
    the held report does (summary.json and its JSON the same, but for where the files went, and
    the same four figures). A run the stream cannot take, or one whose estimate frames turn out
    out of turn, is still the one-line error; so is a budget the run alone does not fit."""
    from hil.cli.main import main

    swapped = _swapped_estimates(tmp_path / "swapped.mcap", 2, 777)
    small = _ref_again(tmp_path / "small-chunks.mcap", lambda fr: [fr.frame(k) for k in range(len(fr))], chunk_size=1 << 14)
    assert main(["report", str(REF), "--out", str(tmp_path / "held"), "--json"]) == 0
    held = json.loads(capsys.readouterr().out)
    assert main(["report", str(small), "--out", str(tmp_path / "small-held"), "--json"]) == 0
    held_small = json.loads(capsys.readouterr().out)  # the bus's loads, summed chunk by chunk, differ from REF's in the last digit
    rec = recording.read(REF, accelerations=False, status=False)
    need = sum(c.nbytes for f in rec.channels.values() for c in (f.t_ns, f.flags, f.length, f.data, f.before) if c is not None)
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: need + sum(len(v) for v in rec.attachments.values()) - 1)
    assert main(["report", str(REF), "--out", str(tmp_path / "streamed")]) == 0
    out, err = capsys.readouterr()
    assert "reporting them as they are read" in err and "latency (envelope on the bus to estimate on the bus): p50" in out
    assert main(["report", str(REF), "--out", str(tmp_path / "streamed"), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    files = got.pop("files"), held.pop("files")
    assert got == held and [Path(f).name for f in files[0].values()] == [Path(f).name for f in files[1].values()]
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("held", "streamed"))
    assert a.pop("files") != b.pop("files") and a == b
    srec, srun = recording.load(swapped, estimates="placing", latency=False)
    assert report.streamable(srec, srun) and not report.streamed(swapped, srec, srun, srec.scenario().window)  # out of turn, found as read
    assert main(["report", str(swapped), "--out", str(tmp_path / "swapped"), "--json"]) == 2
    assert "memory budget" in capsys.readouterr().err
    # the run read, but not with what the scan holds besides it (its spectra's rings and segments,
    # the latency: here made as large as an hour's ten times over, the reference's being small)
    srec, srun = recording.load(small, estimates="placing", latency=False)
    with monkeypatch.context() as m:
        m.setattr(report._Welch, "pushed_bytes", staticmethod(lambda streams, n: 3 << 30))
        assert main(["report", str(small), "--out", str(tmp_path / "not"), "--json"]) == 2
        assert "reporting" in capsys.readouterr().err
    w0, w1 = report.window_positions(srun, srun.sample_index, srec.scenario().window)
    read = recording.read(small, estimates="placing", latency=False).held_bytes()  # the read's count, with its estimates' bytes
    need = max(read, srec.held_bytes() + report._Welch.pushed_bytes(3, w1 - w0) + 4 * 10_000)
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: need)
    code = main(["report", str(small), "--out", str(tmp_path / "small"), "--json"])
    assert code == 0, capsys.readouterr().err
    got = json.loads(capsys.readouterr().out)
    assert got.pop("files") and held_small.pop("files") and got == held_small
    monkeypatch.setattr(report, "streamable", lambda rec, run: False)
    assert main(["report", str(REF), "--out", str(tmp_path / "not"), "--json"]) == 2
    assert "memory budget" in capsys.readouterr().err
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: 100_000)  # not even the run without its estimates
    assert main(["report", str(REF), "--out", str(tmp_path / "not"), "--json"]) == 2
    assert "memory budget" in capsys.readouterr().err


def test_a_read_that_may_foresee_its_end_stops_early_only_where_the_whole_would_pass_the_budget_by_far(monkeypatch, tmp_path):
    """read_channels(foresee=True) on a file read at an even rate: where the whole would hold
    twice the budget it stops after a twentieth of the file or so, saying it foresaw it; where the
    whole fits (to the byte), or passes the budget by less than the margin, it reads as without
    foresight (to the end, or to the budget)."""
    path = _ref_again(tmp_path / "small-chunks.mcap", lambda fr: [fr.frame(k) for k in range(len(fr))], chunk_size=1 << 14)
    sel = recording.selection(status=False, latency=False)
    need = recording.read(path, status=False, latency=False).held_bytes()  # these channels, as the budget counts them
    seen = []
    real = framebatch.Collector.add

    def add(self, piece, fraction=1.0, placed=None):
        seen.append(fraction)
        return real(self, piece, fraction, placed)
    monkeypatch.setattr(framebatch.Collector, "add", add)
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: need // 2)
    with pytest.raises(recording.TooLarge, match="foreseen from the first") as e:
        mcap_io.read_channels(path, sel, foresee=True)
    assert e.value.foreseen and mcap_io.FORESEE_FROM <= seen[-1] < 0.2
    seen.clear()
    with pytest.raises(recording.TooLarge, match="needs more than") as e:
        mcap_io.read_channels(path, sel)
    assert not e.value.foreseen and seen[-1] > 0.4
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: int(need / 1.1))  # passed by less than the margin: at the budget
    with pytest.raises(recording.TooLarge, match="needs more than") as e:
        mcap_io.read_channels(path, sel, foresee=True)
    assert not e.value.foreseen
    seen.clear()
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: need)  # fits, to the byte
    got = mcap_io.read_channels(path, sel, foresee=True)
    assert seen[-1] > 0.99 and len(got.channels[wire.ENVELOPE]) == 10_000  # the last chunk; the summary follows it


def test_hil_report_and_replay_that_foresee_a_recording_too_large_stream_it_and_read_it_whole_where_the_stream_cannot(
        forced_long, monkeypatch, capsys, tmp_path):
    """With a budget the held read would pass by far, hil report and hil replay --offline stop
    reading it early and stream it, with the held commands' output. Where the stream cannot take
    the run, a foreseen stop is no verdict: the whole read decides (here, made to foresee a
    recording that fits, it reads and reports it)."""
    from hil.cli.main import main

    small = _ref_again(tmp_path / "small-chunks.mcap", lambda fr: [fr.frame(k) for k in range(len(fr))], chunk_size=1 << 14)
    assert main(["report", str(small), "--out", str(tmp_path / "held"), "--json"]) == 0
    report_held = json.loads(capsys.readouterr().out)
    assert main(["replay", str(small), "--offline", "--json"]) == 0
    replay_held = json.loads(capsys.readouterr().out)
    need = {"report": recording.read(small, accelerations=False, status=False).held_bytes(),  # as each command reads it
            "replay": recording.read(small, status=False, latency=False).held_bytes()}
    placing = recording.read(small, estimates="placing", latency=False).held_bytes()
    assert placing < min(need.values()) / 2.5  # the run alone fits half
    stops = []  # each read stopped as too large: foreseen or not
    real = mcap_io.read_channels

    def spy(*a, **k):
        try:
            return real(*a, **k)
        except TooLarge as e:
            stops.append(e.foreseen)
            raise
    monkeypatch.setattr(mcap_io, "read_channels", spy)
    with monkeypatch.context() as m:
        m.setattr(mcap_io, "memory_budget_bytes", lambda: need["report"] // 2)
        assert main(["report", str(small), "--out", str(tmp_path / "streamed"), "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        assert stops == [True] and got.pop("files") and report_held.pop("files") and got == report_held
        m.setattr(mcap_io, "memory_budget_bytes", lambda: need["replay"] // 2)
        assert main(["replay", str(small), "--offline", "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        assert stops == [True, True]
        assert got.pop("path") == "streamed" and got == {k: v for k, v in replay_held.items() if k != "path"}
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: max(need.values()))  # both fit
    monkeypatch.setattr(mcap_io, "FORESEE_MARGIN", 1e-3)  # and are foreseen too large
    monkeypatch.setattr(report, "streamable", lambda rec, run: False)
    stops.clear()
    assert main(["report", str(small), "--out", str(tmp_path / "whole"), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert stops == [True] and got.pop("files") and got == report_held
    stops.clear()
    assert main(["replay", str(small), "--offline", "--json"]) == 0
    assert stops == [True] and json.loads(capsys.readouterr().out) == replay_held
