"""Readers bound what they allocate from sizes a recording declares, and damage is a warning or a
one-line error, never a traceback (issue 12).

Compression bombs are built here: a zstd chunk of zeros that expands 30000 times, a chunk whose
zstd frame header claims far more than the chunk declares, a batch counting more frames than its
bytes hold, an LZ4 chunk of zeros. They are read by ``hil info``, ``hil export`` and
:func:`read_recording` in a child process whose peak RSS is measured. A recording over the memory
budget is refused whole (one line naming both sizes) and streamed by info and export. Zeroed and
damaged metadata leave the frames readable. A fixed-seed loop of 240 mutations of a small
recording (bit flips, chunk-header flips, truncations, zeroed ranges) goes through the in-process
CLI: exit 0 or 2, and exit 2 is one line.
"""

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import zstandard

from hil import scenario
from hil.bus.interface import Frame
from hil.cli.main import main
from hil.errors import UsageError
from hil.protocol import wire
from hil.recording import framebatch, mcap_io
from hil.recording import reader as recording

ROOT = Path(__file__).resolve().parent.parent
REF = ROOT / "recordings" / "reference" / "paper-case2.mcap"
MAGIC = b"\x89MCAP0\r\n"
CHUNK, CHANNEL, MESSAGE, HEADER, FOOTER, DATA_END, METADATA, ATTACHMENT = 0x06, 0x04, 0x05, 0x01, 0x02, 0x0F, 0x0C, 0x09
#: a bomb's frames: 50 M all-zero frames, 700 MB of batch from ~22 KB of zstd. Read without
#: bounds this took 1.5 GB (the 100 M-frame file of the issue took 3.1 GB and 14 s in hil info)
BOMB_FRAMES = 50_000_000
#: the peak RSS a child reading a bomb may reach. What it costs bounded is the interpreter with
#: numpy, mcap, cantools, python-can and hil imported, ~60-110 MB measured (hil info on the
#: reference recording, decoding it, peaks at ~190 MB); unbounded, the bomb costs 1.5 GB and more.
#: 500 MB sits well between, so the assertion fails exactly when a bomb is expanded
RSS_CEILING_MB = 500


# --- hand-made MCAP -----------------------------------------------------------------------------

def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _channel(cid: int = 1, topic: str = mcap_io.FRAMES_TOPIC, encoding: str = mcap_io.FRAMES_ENCODING) -> bytes:
    return _rec(CHANNEL, struct.pack("<HH", cid, 0) + _s(topic) + _s(encoding) + struct.pack("<I", 0))


def _message_head(data_len: int, cid: int = 1) -> bytes:
    return struct.pack("<BQ", MESSAGE, 22 + data_len) + struct.pack("<HIQQ", cid, 1, 0, 0)


def _chunk(compression: str, data: bytes, declared: int, crc: int = 0) -> bytes:
    return _rec(CHUNK, struct.pack("<QQQI", 0, 0, declared, crc) + _s(compression) + struct.pack("<Q", len(data)) + data)


def _file(*records: bytes) -> bytes:
    return MAGIC + _rec(HEADER, _s("") + _s("test")) + b"".join(records) + _rec(DATA_END, struct.pack("<I", 0)) \
        + _rec(FOOTER, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def _zero_batch_zstd(n_frames: int, content_size: bool = True) -> tuple[bytes, int, int]:
    """(zstd data, uncompressed size, CRC) of a chunk holding the /can/frames channel and one batch
    of ``n_frames`` all-zero frames, compressed as it is made (the 14 n bytes are never held)."""
    head = _channel() + _message_head(framebatch.HEADER + 14 * n_frames) + framebatch.MAGIC + bytes([1, 0, 0, 0]) \
        + struct.pack("<I", n_frames)
    total = len(head) + 14 * n_frames
    c = zstandard.ZstdCompressor(level=1, write_content_size=content_size).compressobj(size=total if content_size else -1)
    parts, crc = [c.compress(head)], zlib.crc32(head)
    zeros, left = bytes(4 << 20), 14 * n_frames
    while left:
        k = min(left, len(zeros))
        parts.append(c.compress(zeros[:k]))
        crc = zlib.crc32(zeros[:k], crc)
        left -= k
    parts.append(c.flush())
    return b"".join(parts), total, crc


@pytest.fixture(scope="module")
def bombs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bombs")
    data, total, crc = _zero_batch_zstd(BOMB_FRAMES)
    # 1: an honest chunk (true size and CRC) that expands 30000 times
    (d / "zstd.mcap").write_bytes(_file(_chunk("zstd", data, total, crc)))
    # 2: a chunk declaring a plausible 1 MB whose zstd frame header claims the 700 MB (zstandard's
    # one-shot decompress, which mcap's reader calls, allocates what the header claims)
    (d / "header.mcap").write_bytes(_file(_chunk("zstd", data, 1 << 20)))
    # 3: an uncompressed batch counting 4 G frames in 100 bytes
    batch = framebatch.MAGIC + bytes([1, 0, 0, 0]) + struct.pack("<I", 2**32 - 1) + bytes(100)
    inner = _channel() + _message_head(len(batch)) + batch
    (d / "count.mcap").write_bytes(_file(_chunk("", inner, len(inner))))
    return d


def _measured(args: list[str], cwd: Path) -> dict:
    """Run ``args`` in a child of a fresh interpreter that reports the child's peak RSS: that
    interpreter has no other child, so RUSAGE_CHILDREN is this one's alone."""
    probe = ("import json, resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
             "print(json.dumps({'code': r.returncode, 'out': r.stdout, 'err': r.stderr, "
             "'rss_mb': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))")
    r = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, cwd=cwd, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("bomb, says", [("zstd.mcap", "compression bomb"), ("header.mcap", "decompresses to more than"),
                                        ("count.mcap", "needs at least")])
def test_bombs_end_in_bounded_memory_with_a_warning(bombs, tmp_path, bomb, says):
    path = bombs / bomb
    assert path.stat().st_size < 64_000  # ~22 KB of zstd: small files, huge declarations
    hil = [sys.executable, "-m", "hil"]
    info = _measured([*hil, "info", "--json", str(path)], ROOT)
    assert info["code"] == 0 and "Traceback" not in info["err"], info["err"]
    got = json.loads(info["out"])
    assert got["frames"] == 0 and any(says in w for w in got["warnings"]), got["warnings"]
    log = tmp_path / "x.log"
    export = _measured([*hil, "export", str(path), "-o", str(log)], ROOT)
    assert export["code"] == 0 and "Traceback" not in export["err"] and says in export["err"], export["err"]
    assert log.stat().st_size < 1000 and export["out"].startswith("0 frames")
    code = f"from hil.recording import mcap_io; f = mcap_io.read_recording({str(path)!r}); print(len(f.frames), f.warnings)"
    py = _measured([sys.executable, "-c", code], ROOT)
    assert py["code"] == 0 and py["out"].startswith("0 ") and says in py["out"], py["err"]
    for name, r in (("info", info), ("export", export), ("read_recording", py)):
        assert r["rss_mb"] < RSS_CEILING_MB, f"{name} on {bomb}: {r['rss_mb']:.0f} MB"


def test_bounds_leave_real_recordings_alone():
    """The reference recording reads whole, no warning, every chunk far under the ratio ceiling
    (the ceiling is 8 times the most any recording was measured to reach, ~12)."""
    f = mcap_io.read_recording(REF)
    # 2 s of a bench at 10 kHz: 10 000 ENVELOPE frames a second and the rest
    assert f.warnings == [] and f.complete and len(f.frames) > 20_000 and f.compression == {"zstd"}
    ratios = []
    data = REF.read_bytes()
    off = 8
    while off + 9 <= len(data):
        op, n = data[off], int.from_bytes(data[off + 1:off + 9], "little")
        if op == CHUNK:
            declared = int.from_bytes(data[off + 25:off + 33], "little")
            clen = int.from_bytes(data[off + 37:off + 41], "little")
            packed = int.from_bytes(data[off + 41 + clen:off + 49 + clen], "little")
            ratios.append(declared / packed)
        off += 9 + n
    assert ratios and max(ratios) < 12 <= mcap_io.MAX_CHUNK_RATIO / 8


def test_chunk_bounds_by_format(tmp_path):
    """LZ4 and uncompressed chunks: an honest one reads; zeros in LZ4 (a ratio of ~240) and an
    uncompressed chunk declaring more than its bytes are skipped; a record longer than the file
    ends the read with what came before kept."""
    import lz4.frame

    frames = [Frame(0x100 + k, bytes([k]) * 8, False, 1_000 + k) for k in range(50)]
    batch = framebatch.pack([f.t_ns for f in frames], [f.frame_id for f in frames], [0] * 50, [f.data for f in frames])
    inner = _channel() + _message_head(len(batch)) + batch
    honest = _chunk("lz4", lz4.frame.compress(inner), len(inner), zlib.crc32(inner))
    zeros = bytes(4 << 20)
    lz4_bomb = _chunk("lz4", lz4.frame.compress(zeros), len(zeros))
    lying = _chunk("", inner, len(inner) * 2)
    p = tmp_path / "lz4.mcap"
    p.write_bytes(_file(honest, lz4_bomb, lying, honest))
    f = mcap_io.read_recording(p)
    assert len(f.frames) == 100 and f.frames.data[:50, 0].tolist() == list(range(50)) and f.compression == {"lz4"}
    assert any("compression bomb" in w for w in f.warnings) and any("cannot hold" in w for w in f.warnings)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(MAGIC + _rec(HEADER, _s("") + _s("t")) + honest + struct.pack("<BQ", CHUNK, 1 << 60) + bytes(30))
    f = mcap_io.read_recording(cut)
    assert len(f.frames) == 50 and not f.complete and any("declares 1152921504606846976 bytes" in w for w in f.warnings)


# --- the memory budget ---------------------------------------------------------------------------

def _small_recording(path: Path, n_env: int = 200, chunk_size: int = 2048) -> Path:
    """A bench-like recording (session metadata and attachments) of ``n_env`` ENVELOPE frames (200:
    less than one turn of the 8-bit frame counter) and an unknown id, in several small chunks."""
    scn = scenario.load("paper-case1", ["scenario.duration_s=1.0"])
    meta = {"hil": {"hil": "test"}, "scenario": {"name": scn.name, "sample_rate_hz": scn.sample_rate_hz, "duration_s": scn.duration_s,
                                                 "demodulator_slots": "0=type2", "overrides": json.dumps(["scenario.duration_s=1.0"]),
                                                 "data_json": json.dumps(scn.data)}}
    att = {"hil.dbc": ("text/plain", wire.dbc_text()), f"{scn.name}.toml": ("application/toml", scn.source_text)}
    t0 = 1_700_000_000_000_000_000
    with mcap_io.Recorder(path, meta, att, chunk_size=chunk_size, record_span_s=0.004) as rec:
        for j in range(n_env):
            t = t0 + 200_000 * j
            batch = [Frame(wire.frame_id(wire.ENVELOPE), wire.envelope_payload(2 * j, (2048 + j % 7, 2050), (3000, 3001 + j % 5)), False, t)]
            if j % 40 == 0:
                batch.append(Frame(0x7F0, b"\x01\x02", False, t + 1000))
            rec.write_batch(batch)
    return path


def _cli(argv, capsys) -> tuple[int, str, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def test_a_recording_over_the_budget_is_refused_whole_and_streamed_by_info_and_export(tmp_path, monkeypatch, capsys):
    path = _small_recording(tmp_path / "r.mcap", n_env=2000)
    full = mcap_io.read_recording(path)
    tally = mcap_io.ReadTally()
    for cols in mcap_io.stream_recording(path)[1]:
        tally.add(cols)
    assert len(full.frames) == 2050 and tally.frames == 2050
    channels = mcap_io.read_channels(path, recording.selection())  # what hil report and hil info hold of it
    held = sum(getattr(f, c).nbytes for f in channels.channels.values() for c in ("t_ns", "flags", "length", "data", "before")
               if getattr(f, c) is not None)
    assert held < tally.bytes  # the channels a command decodes are less than every frame
    budget = held // 2  # half of that (and of what reading it whole holds); every chunk (~4 kB) fits
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: budget)
    with pytest.raises(UsageError) as e:
        mcap_io.read_recording(path)
    msg = str(e.value)
    assert "\n" not in msg and f"budget of {budget / 1e6:.0f} MB" in msg and "needs more than" in msg and "stream" in msg
    code, out, err = _cli(["info", "--json", path], capsys)
    assert code == 0, err
    got = json.loads(out)
    assert got["frames"] == 2050 and got["messages"]["ENVELOPE"] == 2000 and got["duration_s"] == pytest.approx(1999 * 200e-6, abs=1e-5)
    assert "error" in got["envelope"] and any("not decoded" in w for w in got["warnings"])
    log = tmp_path / "all.log"
    code, out, err = _cli(["export", path, "-o", log], capsys)
    assert code == 0 and out.startswith("2050 frames"), err
    assert len(log.read_text().splitlines()) == 2050
    # MDF4: every frame is written from the one read; the decoded channels, over the budget, are left out and said so
    from hil.bus import mdf
    mf4 = tmp_path / "all.mf4"
    code, out, err = _cli(["export", path, "-o", mf4], capsys)
    assert code == 0 and out.startswith("2050 frames") and "decoded: none" in out, err
    assert "decoded channels left out" in err and "memory budget" in err
    assert mdf.read_frames(mf4, framebatch.FLAG_FD, framebatch.FLAG_BRS, framebatch.FLAG_EXTENDED, 10_000)[0].size == 2050
    code, out, err = _cli(["report", path, "--no-figures"], capsys)  # a command that needs it whole: one line
    assert code == 2 and len(err.strip().splitlines()) == 1 and "memory budget" in err
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: 1500)  # now a single chunk is over it
    code, out, err = _cli(["info", path], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "budget of 1500 bytes" in err and "chunk record" in err


def test_an_attachment_over_the_budget_is_passed_over_unread(tmp_path, monkeypatch):
    path = _small_recording(tmp_path / "r.mcap")
    assert len(wire.dbc_text()) > 20_000  # the DBC attachment; the frames and the other records are smaller
    monkeypatch.setattr(mcap_io, "memory_budget_bytes", lambda: 20_000)
    f = mcap_io.read_recording(path)
    assert len(f.frames) == 205 and "hil.dbc" not in f.attachments and "paper-case1.toml" in f.attachments
    assert any("over the memory budget of 20000 bytes" in w and "attachment record" in w for w in f.warnings)


def test_the_budget_is_half_this_machines_memory():
    import os

    ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    b = mcap_io.memory_budget_bytes()
    assert 0 < b <= ram // 2 and b > 64 << 20  # any machine that runs the suite has more than 128 MB
    # a process limit (ulimit -v) counts too: half of a 4 GiB address space at most
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (4 << 30, resource.RLIM_INFINITY)); "
            "from hil.recording import mcap_io; print(mcap_io.memory_budget_bytes())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 0 < int(r.stdout) <= 2 << 30


def test_info_streams_the_same_description_it_computed_whole():
    """Streamed counts and gaps equal the whole-file computation on a recording in time order."""
    f = mcap_io.read_recording(REF)
    from hil.cli import info

    got = info.info(str(REF), gap_ms=0.5)
    t = np.sort(f.frames.t_ns)
    dt = np.diff(t)
    big = np.flatnonzero(dt > 0.5e6)[:info.MAX_GAPS]
    assert got["frames"] == len(f.frames) and got["start_ns"] == int(t[0]) and got["end_ns"] == int(t[-1])
    assert [g["gap_ms"] for g in got["arrival_gaps"]] == [float(dt[k] / 1e6) for k in big] and len(big) > 0
    ids, counts = np.unique(f.frames.id, return_counts=True)
    assert sorted(got["messages"].values()) == sorted(counts.tolist())


# --- damaged metadata ----------------------------------------------------------------------------

def _zero(path: Path, needle: bytes, out: Path) -> Path:
    data = path.read_bytes()
    k = data.index(needle)
    out.write_bytes(data[:k] + bytes(len(needle)) + data[k + len(needle):])
    return out


def test_zeroed_metadata_is_a_warning_and_the_frames_still_read(tmp_path, capsys):
    path = _small_recording(tmp_path / "r.mcap")
    good = mcap_io.read_recording(path)
    scn = scenario.load("paper-case1", ["scenario.duration_s=1.0"])
    bad = _zero(path, json.dumps(scn.data).encode(), tmp_path / "zeroed.mcap")  # the value of scenario.data_json
    f = mcap_io.read_recording(bad)
    assert len(f.frames) == len(good.frames) == 205 and np.array_equal(f.frames.data, good.frames.data)
    assert any("scenario.data_json is damaged" in w for w in f.warnings) and "data_json" not in f.metadata["scenario"]
    rec = recording.Recording(f.path, f.frames, f.metadata, f.attachments, f.warnings, f.complete)
    assert rec.scenario().name == "paper-case1"  # from the TOML attachment and the overrides instead
    code, out, err = _cli(["info", bad], capsys)
    assert code == 0 and "scenario.data_json is damaged" in out and "205 frames" in out, err
    assert "envelope: 400 samples" in out  # decoded all the same
    # the overrides and slots zeroed too, and the TOML attachment's text: only the frames are left
    data = bad.read_bytes()
    for needle in (b'["scenario.duration_s=1.0"]', b"0=type2", scn.source_text.encode()[:200]):
        k = data.index(needle)
        data = data[:k] + bytes(len(needle)) + data[k + len(needle):]
    worse = tmp_path / "worse.mcap"
    worse.write_bytes(data)
    f = mcap_io.read_recording(worse)
    assert len(f.frames) == 205 and not any(k.endswith(".toml") for k in f.attachments)
    assert {"overrides", "demodulator_slots", "data_json"}.isdisjoint(f.metadata["scenario"])
    assert any("fails its CRC" in w for w in f.warnings)  # the attachment's own CRC
    code, out, err = _cli(["info", worse], capsys)
    assert code == 0 and "205 frames" in out and "envelope: 400 samples" in out, err
    code, out, err = _cli(["export", worse, "-o", tmp_path / "w.log"], capsys)
    assert code == 0 and out.startswith("205 frames") and "warning:" in err


def test_metadata_that_is_not_utf8_skips_that_record_only(tmp_path, capsys):
    path = _small_recording(tmp_path / "r.mcap")
    data = bytearray(path.read_bytes())
    k = data.index(b"paper-case1", data.index(b"scenario"))
    data[k] = 0xFF  # not UTF-8: the record cannot be read, the rest can
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    f = mcap_io.read_recording(bad)
    assert len(f.frames) == 205 and any("metadata record" in w and "skipped" in w for w in f.warnings)
    assert "hil" in f.metadata and "hil.dbc" in f.attachments


def test_decoded_json_that_is_damaged_is_skipped(tmp_path, caplog):
    path = _small_recording(tmp_path / "r.mcap", chunk_size=1 << 20)
    n = len(list(mcap_io.iter_decoded(path, "/can/ENVELOPE")))
    assert n > 0
    # an uncompressed copy whose first decoded ENVELOPE message is zeroed (no CRC in its chunk)
    with open(path, "rb") as src:
        from mcap.reader import make_reader

        msgs = [(ch.topic, m) for _s, ch, m in make_reader(src).iter_messages(log_time_order=False)]
    body = b"".join([_channel(1), _channel(2, "/can/ENVELOPE", "json")]
                    + [_message_head(len(m.data), 1 if t == mcap_io.FRAMES_TOPIC else 2) + m.data
                       for t, m in msgs if t in (mcap_io.FRAMES_TOPIC, "/can/ENVELOPE")])
    first = next(m for t, m in msgs if t == "/can/ENVELOPE").data
    k = body.index(first)
    body = body[:k] + bytes(len(first)) + body[k + len(first):]
    bad = tmp_path / "json.mcap"
    bad.write_bytes(_file(_chunk("", body, len(body))))
    with caplog.at_level("WARNING"):
        got = list(mcap_io.iter_decoded(bad, "/can/ENVELOPE"))
    assert len(got) == n - 1 and "is not JSON" in caplog.text
    assert len(mcap_io.read_recording(bad).frames) == 205


# --- mutations through the CLI -------------------------------------------------------------------

def _chunk_offsets(data: bytes) -> list[int]:
    out, off = [], 8
    while off + 9 <= len(data):
        op, n = data[off], int.from_bytes(data[off + 1:off + 9], "little")
        if op == CHUNK:
            out.append(off)
        off += 9 + n
    return out


def _mutate(data: bytes, kind: str, rng, chunks: list[int]) -> tuple[bytes, str]:
    b = bytearray(data)
    if kind == "flip":
        offs = rng.integers(0, len(b), rng.integers(1, 4))
        for o in offs:
            b[o] ^= 1 << int(rng.integers(0, 8))
        return bytes(b), f"flip at {offs.tolist()}"
    if kind == "header":  # the chunk header: record length, times, uncompressed size, CRC, compression, data length
        o = int(chunks[rng.integers(0, len(chunks))] + 1 + rng.integers(0, 48))
        b[o] ^= 1 << int(rng.integers(0, 8))
        return bytes(b), f"chunk header flip at {o}"
    if kind == "truncate":
        n = int(rng.integers(0, len(b)))
        return bytes(b[:n]), f"truncated to {n}"
    a = int(rng.integers(0, len(b)))
    n = int(rng.integers(1, 512))
    b[a:a + n] = bytes(len(b[a:a + n]))
    return bytes(b), f"zeroed {a}..{a + n}"


def test_mutated_recordings_exit_0_or_2_with_one_line(tmp_path, capsys):
    """240 mutations (fixed seed), each through hil info and hil export in-process, and every
    eighth through hil report, which decodes the scenario too (damaged metadata was a
    JSONDecodeError traceback there)."""
    src = _small_recording(tmp_path / "r.mcap")
    data = src.read_bytes()
    chunks = _chunk_offsets(data)
    assert len(chunks) >= 4
    rng = np.random.default_rng(12)
    codes = {0: 0, 2: 0}
    kinds = ("flip", "header", "truncate", "zero")
    f = tmp_path / "m.mcap"
    for i in range(240):
        mutated, desc = _mutate(data, kinds[i % 4], rng, chunks)
        f.write_bytes(mutated)
        report = [["report", f, "--no-figures", "--out", tmp_path / "rep"]] if i % 8 == 0 else []
        for argv in (["info", f], ["export", f, "-o", tmp_path / "m.log"], *report):
            try:
                code, out, err = _cli(argv, capsys)
            except Exception as e:  # noqa: BLE001 - the failure names the mutation
                pytest.fail(f"mutation {i} ({desc}): {argv[0]} raised {type(e).__name__}: {e}")
            assert code in (0, 2) and "Traceback" not in err, f"mutation {i} ({desc}): {argv[0]} exit {code}: {err}"
            if code == 2:
                assert len(err.strip().splitlines()) == 1 and err.startswith("error: "), f"mutation {i} ({desc}): {err}"
            codes[code] += 1
    assert codes[0] > 300  # most damage is read past with warnings; exit 2 is a file that is not MCAP at all
