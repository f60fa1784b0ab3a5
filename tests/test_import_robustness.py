"""`hil import` of foreign log files (issue 12): bad input ends as one line and exit 2 with nothing
left behind, a cut file imports what is whole with a warning, the printed count and path are what
was written, and no record in the file can make the import allocate without a bound.

The CLI runs in-process (hil.cli.main.main with capsys) so the mutation loop stays fast; one
reproduction also runs as the user runs it, through ``python -m hil``."""

from __future__ import annotations

import json
import os
import random
import struct
import subprocess
import sys
import tracemalloc
import zlib
from pathlib import Path

import pytest

from hil.bus import pycan
from hil.bus.interface import Frame
from hil.cli.main import main
from hil.errors import UsageError
from hil.recording import mcap_io

ROOT = Path(__file__).resolve().parent.parent
T0_NS = 1_700_000_000_000_000_000


def hil(capsys, *args):
    """Run the CLI in-process: (exit code, stdout, stderr lines)."""
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err.strip().splitlines()


def assert_one_line_error(rc, err, needle, tmp_path=None, before=None):
    assert rc == 2 and not any("Traceback" in ln for ln in err), err
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err
    if tmp_path is not None:
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, nothing left behind


def frames(n: int, fd: bool = True) -> list[Frame]:
    """Standard and extended ids, classic and (with ``fd``) CAN FD payloads, 100 us apart."""
    out = []
    for k in range(n):
        is_fd = fd and k % 5 == 0
        out.append(Frame(0x100 + k % 7, bytes([k & 255]) * (12 if is_fd else 8), is_fd, T0_NS + k * 100_000, k % 11 == 0, is_fd))
    return out


def written(tmp_path: Path, suffix: str, n: int = 40, name: str = "base") -> Path:
    """A valid log of ``n`` frames in python-can's format for ``suffix`` (no CAN FD where it has none)."""
    p = tmp_path / f"{name}{suffix}"
    pycan.write_log(p, frames(n, fd=suffix not in pycan.CLASSIC_ONLY_SUFFIXES))
    return p


# --- BLF built by hand (the layout python-can's BLFReader reads), for sizes no writer would write

def blf_can(can_id: int, data: bytes, t_ns: int, size: int | None = None) -> bytes:
    """One CAN_MESSAGE object, header version 1, time in ns."""
    obj_size = 48 if size is None else size
    return (struct.pack("<4sHHLL", b"LOBJ", 32, 1, obj_size, 1) + struct.pack("<LHHQ", 2, 0, 0, t_ns)
            + struct.pack("<HBBL8s", 1, 0, len(data), can_id, data))


def blf_container(inner: bytes, method: int = 2, size: int | None = None) -> bytes:
    packed = zlib.compress(inner) if method == 2 else inner
    obj_size = 32 + len(packed) if size is None else size
    return (struct.pack("<4sHHLL", b"LOBJ", 16, 1, obj_size, 10) + struct.pack("<H6xL4x", method, len(inner)) + packed
            + bytes((32 + len(packed)) % 4))


def blf_file(*containers: bytes, declared_size: int | None = None) -> bytes:
    body = b"".join(containers)
    header = struct.pack("<4sLBBBBBBBBQQLL8H8H", b"LOGG", 144, 5, 0, 0, 0, 2, 6, 8, 1,
                         144 + len(body) if declared_size is None else declared_size, 0, 0, 0, *([0] * 16))
    return header.ljust(144, b"\0") + body


def blf_spanning(n: int, piece_bytes: int = 1000, drop_last: bool = False) -> bytes:
    """``n`` frames in uncompressed containers of ``piece_bytes``: objects run from one container
    into the next, as python-can's and Vector's writers leave them. ``drop_last``: the file a
    writer killed before its last container leaves (its header still says 144 bytes)."""
    inner = b"".join(blf_can(0x100 + k % 7, bytes([k & 255]) * 8, 1_000_000 + 1000 * k) for k in range(n))
    containers = [blf_container(inner[i:i + piece_bytes], method=0) for i in range(0, len(inner), piece_bytes)]
    return blf_file(*containers[:-1], declared_size=144) if drop_last else blf_file(*containers)


def test_the_hand_built_blf_is_what_python_can_reads(tmp_path, capsys):
    # the builder is right: 3 frames in, the same 3 out, with their ids and times (ms after 1970,
    # where python-can's float seconds still hold every ns)
    p = tmp_path / "ok.blf"
    p.write_bytes(blf_file(blf_container(b"".join(blf_can(0x101 + k, bytes(range(8)), 1_000_000 + k) for k in range(3)))))
    got = list(pycan.read_log(p))
    assert [(f.frame_id, f.t_ns, f.data) for f in got] == [(0x101 + k, 1_000_000 + k, bytes(range(8))) for k in range(3)]
    p.write_bytes(blf_spanning(200))
    got = list(pycan.read_log(p))
    assert [(f.frame_id, f.t_ns) for f in got] == [(0x100 + k % 7, 1_000_000 + 1000 * k) for k in range(200)]


# --- reproduction 1: timestamps that are not finite, or outside int64 ns

#: one frame per format, its time left open. TRC times are ms after $STARTTIME (2023-11-14); ASC
#: times must match python-can's \d+\.\d+ or the line is not a frame to it
TEMPLATES = {
    ".log": "(TIME) can0 101#0102030405060708\n",
    ".csv": "timestamp,arbitration_id,extended,remote,error,dlc,data\nTIME,0x101,0,0,0,8,AQIDBAUGBwg=\n",
    ".trc": (";$FILEVERSION=2.1\n;$STARTTIME=45244.925925927084\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
             "      1         TIME DT  1     0101 Rx -  8    01 02 03 04 05 06 07 08\n"),
    ".asc": "date Tue Nov 14 22:13:20.000 2023\nbase hex  timestamps absolute\nno internal events logged\n"
            "TIME 1  101             Rx   d 8 01 02 03 04 05 06 07 08\n",
}
BAD_TIMES = [(".log", "inf"), (".log", "nan"), (".log", "1e308"), (".log", "-5.0"), (".log", "9223372036.854777"),
             (".csv", "inf"), (".csv", "nan"), (".csv", "1e308"), (".csv", "-5.0"),
             (".trc", "inf"), (".trc", "nan"), (".trc", "1e308"), (".trc", "-2e12"),
             (".asc", "1" + "0" * 400 + ".0"), (".asc", "10000000000.0")]


@pytest.mark.parametrize("suffix, good", [(".log", "1700000000.5"), (".csv", "1700000000.5"), (".trc", "0.5"), (".asc", "0.5")])
def test_the_templates_import_with_a_sane_time(tmp_path, capsys, suffix, good):
    # the control: the same file with an ordinary time imports its one frame
    p = tmp_path / f"ok{suffix}"
    p.write_text(TEMPLATES[suffix].replace("TIME", good))
    rc, out, err = hil(capsys, "import", p, "-o", tmp_path / "ok.mcap")
    assert rc == 0 and out.startswith("1 frames from") and err == [], err


@pytest.mark.parametrize("suffix, value", BAD_TIMES)
def test_a_time_that_is_not_finite_or_not_in_int64_ns_is_one_line(tmp_path, capsys, suffix, value):
    p = tmp_path / f"bad{suffix}"
    p.write_text(TEMPLATES[suffix].replace("TIME", value))
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    # the bound and the place are in the message: frame 1, and the line in a text file
    assert_one_line_error(rc, err, "expected a receive time from 0 to 9223372036.854775807 s", tmp_path, [p.name])
    assert "at frame 1 (line " in err[0] and "int64 ns" in err[0]


def test_a_blf_time_past_2262_is_one_line(tmp_path, capsys):
    # a BLF time is u64 ns after the header's start: up to 1.8e10 s, past the int64 ns limit
    p = tmp_path / "late.blf"
    p.write_bytes(blf_file(blf_container(blf_can(0x101, bytes(8), T0_NS) + blf_can(0x102, bytes(8), 2**64 - 1))))
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, "expected a receive time from 0 to 9223372036.854775807 s after 1970", tmp_path, [p.name])
    assert "at frame 2 of" in err[0] and "18446744073.7" in err[0]


def test_the_last_representable_time_imports_exactly(tmp_path, capsys):
    # 9223372036.854775 s is inside int64 ns (limit ...854775807): it imports and reads back as
    # the nearest ns of that float (float64 holds 2^63 ns to within 1024 ns, hence the tolerance)
    p = tmp_path / "edge.log"
    p.write_text("(9223372036.854775) can0 101#01\n")
    rc, out, _ = hil(capsys, "import", p, "-o", tmp_path / "edge.mcap")
    assert rc == 0 and out.startswith("1 frames")
    t = int(mcap_io.read_recording(tmp_path / "edge.mcap").frames.t_ns[0])
    assert abs(t - 9_223_372_036_854_775_000) <= 1024 and t <= 2**63 - 1


def test_the_times_reproduction_through_the_real_entry_point(tmp_path):
    # issue 12's report, run as the user ran it: a traceback (int(round(inf))) before
    p = tmp_path / "inf.log"
    p.write_text("(inf) can0 101#00\n")
    r = subprocess.run([sys.executable, "-m", "hil", "import", str(p), "-o", str(tmp_path / "x.mcap")],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: log file: expected a receive time"), r.stderr
    assert sorted(q.name for q in tmp_path.iterdir()) == ["inf.log"]


# --- reproduction 2: garbage and damaged files; frames that no bus carries

@pytest.mark.parametrize("suffix", pycan.LOG_SUFFIXES)
def test_garbage_is_one_line(tmp_path, capsys, suffix):
    p = tmp_path / f"garbage{suffix}"
    p.write_bytes(random.Random(5).randbytes(3000))
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, "log file: expected", tmp_path, [p.name])


@pytest.mark.parametrize("suffix, text, needle", [
    (".log", "(1.0) can0 FFF#00\n", "expected an 11-bit standard id (0 to 0x7ff) at frame 1 (line 1)"),
    (".csv", "timestamp,arbitration_id,extended,remote,error,dlc,data\n1.0,0x3fffffff,1,0,0,1,AA==\n",
     "expected a 29-bit extended id (0 to 0x1fffffff) at frame 1 (line 2)"),
    (".log", "(1.0) can0 101#" + "00" * 9 + "\n", "expected a classic CAN payload (0 to 8 bytes) agreeing with its DLC"),
    (".log", "(1.0) can0 101##1" + "00" * 13 + "\n", "expected a CAN FD payload (0-8, 12, 16, 20, 24, 32, 48 or 64 bytes)"),
    (".log", "(1.0) can0 101#010\n", "but got 2 bytes with DLC 1"),  # an odd hex digit: python-can makes 2 bytes of DLC 1
    (".csv", "timestamp,arbitration_id,extended,remote,error,dlc,data\n1.0,0x101,0,0,0,8,AAAA\n", "but got 3 bytes with DLC 8"),
    (".log", "(1.0) can0 101#00\n" + "(2.0) can0 102#" + "0" * 70_000 + "\n", "expected lines of at most 65536 characters at frame 2 (line 2)"),
])
def test_a_frame_no_bus_carries_is_one_line(tmp_path, capsys, suffix, text, needle):
    p = tmp_path / f"bad{suffix}"
    p.write_text(text)
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, needle, tmp_path, [p.name])


def test_a_damaged_frame_after_good_ones_leaves_no_partial_recording(tmp_path, capsys):
    # the import streams, so 2000 frames were written before frame 2001: the partial file is removed
    p = written(tmp_path, ".log", 2000)
    with open(p, "a") as f:
        f.write("(1700000001.0) can0 10Z#00\n")
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, "at frame 2001 (line 2001)", tmp_path, [p.name])
    assert "ValueError" in err[0]


def test_a_flipped_blf_object_size_allocates_nothing_like_it(tmp_path, capsys):
    # python-can reads obj_size - 16 bytes as the size says: 2 GiB here. The import refuses it
    # first; tracemalloc's peak (every Python allocation, bytes objects included) stays small
    good = bytearray(written(tmp_path, ".blf", 40).read_bytes())
    assert good[144:148] == b"LOBJ"
    for k, size in enumerate((0x7FFF_FFF0, 15 * 1024 * 1024, 4)):
        bad = good[:]
        struct.pack_into("<L", bad, 144 + 8, size)
        p = tmp_path / f"flip{k}.blf"
        p.write_bytes(bytes(bad))
        tracemalloc.start()
        try:
            rc, _, err = hil(capsys, "import", p, "-o", tmp_path / f"flip{k}.mcap")
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert_one_line_error(rc, err, "log file: expected")
        assert peak < 32 * 2**20, peak  # the file is 1 KB; the bound on one object is 16 MiB
        assert not (tmp_path / f"flip{k}.mcap").exists()


def test_a_zero_size_inner_object_is_an_error_not_an_endless_frame(tmp_path, capsys):
    # python-can's walk does pos = pos + obj_size: with 0 it yields the same frame forever
    p = tmp_path / "zero.blf"
    p.write_bytes(blf_file(blf_container(blf_can(0x101, bytes(8), T0_NS) + blf_can(0x102, bytes(8), T0_NS, size=0), method=0)))
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, "expected a size from 48 to 16777216 bytes for an object of type 1 in the container at byte 144",
                          tmp_path, [p.name])


def test_a_zlib_bomb_is_refused_at_the_bound(tmp_path, capsys):
    # 256 MiB of zeros deflate to ~250 KB: python-can would inflate it in one piece
    z = zlib.compressobj()
    packed = b"".join(z.compress(bytes(1 << 20)) for _ in range(256)) + z.flush()
    obj = struct.pack("<4sHHLL", b"LOBJ", 16, 1, 32 + len(packed), 10) + struct.pack("<H6xL4x", 2, 1 << 28) + packed
    p = tmp_path / "bomb.blf"
    p.write_bytes(blf_file(obj + bytes((32 + len(packed)) % 4)))
    tracemalloc.start()
    try:
        rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert_one_line_error(rc, err, "expected a container that inflates to at most 16777216 bytes at byte 144", tmp_path, [p.name])
    assert peak < 48 * 2**20, peak  # one inflated container (16 MiB + 1) and the file's bytes


def test_python_can_log_lines_become_one_counted_warning(tmp_path, capsys):
    # python-can's TRC reader logs and skips a line it cannot split: one warning naming the line, and
    # the frames it did read
    p = tmp_path / "skip.trc"
    p.write_text(TEMPLATES[".trc"].replace("TIME", "0.5") + "      2         0.6 DT\n" + TEMPLATES[".trc"].splitlines()[-1]
                 .replace("TIME", "0.7") + "\n")
    rc, out, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert rc == 0 and out.startswith("2 frames") and len(err) == 1, err
    assert err[0].startswith("warning: ") and "python-can skipped or questioned 1 record(s) (first at frame 2 (line 5)" in err[0]


def test_an_asc_frame_line_python_can_passes_over_is_a_warning(tmp_path, capsys):
    # python-can's ASC reader skips any line it does not take for a frame: a damaged time too
    line = TEMPLATES[".asc"].splitlines()[-1]
    p = tmp_path / "skip.asc"
    p.write_text(TEMPLATES[".asc"].replace("TIME", "0.5") + line.replace("TIME", "0x6") + "\n" + line.replace("TIME", "0.7") + "\n")
    rc, out, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert rc == 0 and out.startswith("2 frames") and len(err) == 1, err
    assert "1 line(s) look like frames" in err[0] and "(first: line 5)" in err[0]


# --- reproduction 3: nothing to import

@pytest.mark.parametrize("text, needle", [
    ("", "has none"),
    ("\n\n", "has none"),
    ("(1.0) can0 20000080#0000000000000000\n(2.0) can0 101#R\n", "has none (skipped 1 error frames, 1 remote frames)"),
])
def test_a_log_without_data_frames_is_an_error_and_leaves_no_file(tmp_path, capsys, text, needle):
    p = tmp_path / "empty.log"
    p.write_text(text)
    rc, _, err = hil(capsys, "import", p, "-o", tmp_path / "out.mcap")
    assert_one_line_error(rc, err, "log file: expected at least one CAN data frame", tmp_path, [p.name])
    assert needle in err[0]


# --- reproduction 4: a cut BLF

def test_a_half_blf_imports_what_is_whole_and_says_the_rest_is_missing(tmp_path, capsys):
    full = written(tmp_path, ".blf", 6000)  # three 128 KiB containers: the cut falls inside one
    orig = list(pycan.read_log(full))
    half = tmp_path / "half.blf"
    half.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    rc, out, err = hil(capsys, "import", half, "-o", tmp_path / "half.mcap", "--json")
    assert rc == 0 and len(err) == 1 and err[0].startswith("warning: ") and "truncated" in err[0], err
    r = json.loads(out)
    n = r["frames"]
    assert r["truncated"] is True and f"read {n} frames, the rest is missing" in err[0]
    back = mcap_io.read_recording(tmp_path / "half.mcap").frames
    assert 0 < n < len(orig) and len(back) == n
    # never a made-up frame: what was read is the start of the file, frame for frame
    assert [(int(back.id[k]), int(back.t_ns[k]), bytes(back.data[k, : back.length[k]])) for k in range(n)] == \
           [(f.frame_id, f.t_ns, f.data) for f in orig[:n]]


def test_a_blf_cut_between_containers_is_still_seen_as_cut(tmp_path, capsys):
    # no half object left, but the header's file size (written when the writer finished) is larger
    c1 = blf_container(b"".join(blf_can(0x101, bytes(8), T0_NS + k) for k in range(10)))
    c2 = blf_container(b"".join(blf_can(0x102, bytes(8), T0_NS + 10 + k) for k in range(10)))
    p = tmp_path / "cut.blf"
    p.write_bytes(blf_file(c1, c2)[: 144 + len(c1)])
    rc, out, err = hil(capsys, "import", p, "-o", tmp_path / "cut.mcap")
    assert rc == 0 and out.startswith("10 frames") and len(err) == 1, err
    assert f"its header says {144 + len(c1) + len(c2)} bytes but it has {144 + len(c1)}" in err[0]


def test_a_blf_whose_writer_was_killed_ends_in_half_an_object_and_says_so(tmp_path, capsys):
    # 200 objects of 48 bytes in 1000-byte containers, the last container never written: the one
    # before ends inside object 188 (9 * 1000 // 48 = 187 whole): python-can drops the half silently
    p = tmp_path / "killed.blf"
    p.write_bytes(blf_spanning(200, drop_last=True))
    rc, out, err = hil(capsys, "import", p, "-o", tmp_path / "killed.mcap")
    assert rc == 0 and out.startswith("187 frames") and len(err) == 1, (out, err)
    assert "truncated: its last object is cut (24 bytes of it there); read 187 frames, the rest is missing" in err[0]


# --- reproduction 5: the output

def test_a_taken_name_is_not_overwritten_and_the_real_path_is_printed(tmp_path, capsys):
    log = written(tmp_path, ".log", 10)
    taken = tmp_path / "rec.mcap"
    taken.write_bytes(b"earlier run")
    rc, out, _ = hil(capsys, "import", log, "-o", taken)
    assert rc == 0 and out.strip() == f"10 frames from {log} to {tmp_path / 'rec-1.mcap'}"
    rc, out, _ = hil(capsys, "import", log, "-o", taken, "--json")
    assert rc == 0 and json.loads(out)["output"] == str(tmp_path / "rec-2.mcap")
    assert taken.read_bytes() == b"earlier run" and len(mcap_io.read_recording(tmp_path / "rec-2.mcap").frames) == 10


@pytest.mark.parametrize("output, needle", [
    ("DIR", "--output: expected an MCAP file name, but '{d}/DIR' is a directory"),
    ("missing/x.mcap", "--output: expected a file in an existing directory, but '{d}/missing' does not exist"),
    ("FILE/x.mcap", "--output: expected a file in an existing directory, but '{d}/FILE' is not a directory"),
])
def test_the_output_is_checked_before_the_log_is_read(tmp_path, capsys, output, needle):
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("a file")
    log = written(tmp_path, ".log", 10)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, _, err = hil(capsys, "import", log, "-o", tmp_path / output)
    assert_one_line_error(rc, err, needle.format(d=tmp_path), tmp_path, before)
    assert list((tmp_path / "DIR").iterdir()) == []


def test_an_output_directory_nobody_can_write_is_one_line(tmp_path, capsys, monkeypatch):
    log = written(tmp_path, ".log", 10)
    # a directory no file can be created in, whoever runs the test: root passes the permission
    # check and the recorder's create fails; anyone else fails the check
    rc, _, err = hil(capsys, "import", log, "-o", "/proc/hil-import.mcap")
    assert_one_line_error(rc, err, "'/proc")
    assert not Path("/proc/hil-import.mcap").exists()
    # and the message for a directory whose permission bits say no
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    rc, _, err = hil(capsys, "import", log, "-o", tmp_path / "x.mcap")
    assert_one_line_error(rc, err, f"--output: expected a file in a writable directory, but '{tmp_path}' is not writable")
    assert not (tmp_path / "x.mcap").exists()


# --- reproduction 6: a large log streams

@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_memory_does_not_grow_with_the_log(tmp_path, capsys, suffix):
    # tracemalloc peak for 5k and 40k frames, after an import that loads every module: holding the
    # log (as the import did) cost ~250 B a frame, 8.5 MiB more for the large one; streaming keeps
    # both near 1 MiB (a BLF container, the recorder's pending record of <= 8192 frames, the MCAP
    # chunk), so 2 MiB apart fails the old way and leaves room for the per-chunk index
    assert hil(capsys, "import", written(tmp_path, suffix, 10, name="warm"), "-o", tmp_path / "warm.mcap")[0] == 0
    peaks = []
    for n in (5_000, 40_000):
        p = written(tmp_path, suffix, n, name=f"n{n}")
        tracemalloc.start()
        try:
            rc, out, _ = hil(capsys, "import", p, "-o", tmp_path / f"n{n}.mcap")
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert rc == 0 and out.startswith(f"{n} frames")
    assert peaks[1] - peaks[0] < 2 * 2**20, peaks


# --- the mutation loop

def mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(4)
    if kind == 0:  # bit flips
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:  # truncation
        del b[rng.randrange(len(b)):]
    elif kind == 2:  # insertion
        i = rng.randrange(len(b) + 1)
        b[i:i] = rng.randbytes(rng.randint(1, 8))
    else:  # a character a text format gives meaning to
        b[rng.randrange(len(b))] = rng.choice(b"0123456789abcdefx.#-+e ,;\n\r\x00\xff")
    return bytes(b)


def test_mutated_logs_exit_0_or_2_never_a_traceback(tmp_path, capsys):
    rng = random.Random(20240612)
    bases = {s: written(tmp_path, s, 30).read_bytes() for s in pycan.LOG_SUFFIXES}
    bases[".blf2"] = written(tmp_path, ".blf", 3000, name="two").read_bytes()  # two zlib containers
    bases[".blf0"] = blf_spanning(200)  # uncompressed, objects spanning containers: flips reach the objects
    seen = {0: 0, 2: 0}
    for k in range(490):
        kind = list(bases)[k % len(bases)]
        p = tmp_path / f"m{k}{kind[:4]}"
        p.write_bytes(mutate(rng, bases[kind]))
        out_path = tmp_path / f"m{k}.mcap"
        rc, out, err = hil(capsys, "import", p, "-o", out_path)
        assert rc in (0, 2) and not any("Traceback" in ln for ln in err), (k, kind, err)
        seen[rc] += 1
        if rc == 2:
            assert len(err) == 1 and err[0].startswith("error: log file: "), (k, kind, err)
            assert not out_path.exists()
        else:
            assert all(ln.startswith("warning: ") for ln in err), (k, kind, err)
            n = int(out.split()[0])
            assert out.startswith(f"{n} frames from {p} to {out_path}")
            back = mcap_io.read_recording(out_path)
            assert back.complete and len(back.frames) == n > 0
            fr = back.frames
            assert ((fr.id <= 0x7FF) | ((fr.flags & 1) == 1)).all() and (fr.id <= 0x1FFFFFFF).all()
            assert ((fr.length <= 8) | ((fr.flags & 2) == 2)).all() and (fr.t_ns >= 0).all()
        p.unlink()
        out_path.unlink(missing_ok=True)
    # both outcomes happen: a loop where every mutation failed (or passed) would test little
    assert seen[0] >= 40 and seen[2] >= 40, seen


def test_export_refuses_can_fd_where_python_can_would_drop_it(tmp_path):
    # python-can's TRC writer drops FD frames (with a log line), its CSV has no FD column
    for suffix in pycan.CLASSIC_ONLY_SUFFIXES:
        p = tmp_path / f"x{suffix}"
        with pytest.raises(UsageError, match=f"expected classic CAN frames only for a {suffix} file.*frame 1 "):
            pycan.write_log(p, frames(3))
        assert not p.exists()
        assert pycan.write_log(p, frames(3, fd=False)) == 3 and len(list(pycan.read_log(p))) == 3
