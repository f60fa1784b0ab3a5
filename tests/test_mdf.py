"""ASAM MDF4 (hil export -o F.mf4, hil import F.mf4): asammdf's own extract_bus_logging with our DBC
decodes every signal of every frame to what hil decodes; python-can's MF4 reader reads the file
frame for frame; the decoded groups hold the recording's estimates and truth; import gives the
frames back. Without the extra: one line naming it."""

import json
import re
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from asammdf import MDF

from hil.bus import mdf
from hil.cli.main import main
from hil.protocol import wire
from hil.recording import framebatch, mcap_io, reader

ROOT = Path(__file__).resolve().parent.parent
REF = ROOT / "recordings" / "reference" / "paper-case2.mcap"
DBC = ROOT / "protocols" / "hil.dbc"
FLAGS = (framebatch.FLAG_FD, framebatch.FLAG_BRS, framebatch.FLAG_EXTENDED)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("mdf") / "ref.mf4"
    assert main(["export", str(REF), "-o", str(out)]) == 0
    return out, mcap_io.read_recording(REF).frames


def test_asammdf_decodes_every_signal_as_hil_does(exported):
    path, frames = exported
    t0 = int(frames.t_ns[0])
    ours: dict = {}  # (frame id, signal) -> [(t_s, physical value, raw value)]
    for k in range(len(frames)):
        f = frames.frame(k)
        d = wire.decode(f.frame_id, f.data)
        if d is None:
            continue
        raw = wire.decode(f.frame_id, f.data, scaling=False)[1]
        for sig, v in d[1].items():
            ours.setdefault((f.frame_id, sig), []).append(((f.t_ns - t0) / 1e9, float(v), int(raw[sig])))
    with MDF(str(path)) as m:
        out = m.extract_bus_logging({"CAN": [(str(DBC), 0)]})
        compared = set()
        for gi, g in enumerate(out.groups):
            hit = re.search(r"ID=0x([0-9A-Fa-f]+)", g.channel_group.acq_name or "")
            if not hit:
                continue
            fid = int(hit.group(1), 16)
            for ch in g.channels:
                if (fid, ch.name) not in ours:
                    continue
                want = ours[(fid, ch.name)]
                raw = out.get(ch.name, group=gi, raw=True)
                assert raw.samples.size == len(want), (hex(fid), ch.name)
                np.testing.assert_array_equal(raw.samples.astype(np.int64), [r for _, _, r in want], err_msg=ch.name)
                np.testing.assert_allclose(raw.timestamps, [t for t, _, _ in want], atol=1e-9)
                phys = out.get(ch.name, group=gi)
                if phys.samples.dtype.kind in "fiu":  # a signal with a value table reads as its names
                    np.testing.assert_allclose(phys.samples.astype(float), [v for _, v, _ in want], rtol=1e-12, atol=0,
                                               err_msg=ch.name)
                compared.add((fid, ch.name))
    # every signal of every message in the recording (multiplexed pages too)
    assert compared == set(ours), sorted(set(ours) - compared)[:10]


def test_the_dbc_is_attached_and_python_can_reads_the_frames(exported):
    path, frames = exported
    with MDF(str(path)) as m:
        data, name, _md5 = m.extract_attachment(0)
    assert name.name == "hil.dbc" and data == DBC.read_bytes()
    got = list(can.io.MF4Reader(str(path)))
    assert len(got) == len(frames)
    for k in (0, 1, len(frames) // 2, len(frames) - 1):
        f = frames.frame(k)
        assert (got[k].arbitration_id, bytes(got[k].data), got[k].is_fd) == (f.frame_id, f.data, f.fd)
        assert got[k].timestamp == pytest.approx(f.t_ns / 1e9, abs=1e-6)


def test_decoded_groups_hold_the_recording_s_estimates_and_truth(exported):
    path, _ = exported
    _rec, run = reader.load(str(REF))
    with MDF(str(path)) as m:
        for name, st in run.estimates.items():
            np.testing.assert_array_equal(m.get(f"hil.{name}.position").samples, st.theta_rad)
            np.testing.assert_array_equal(m.get(f"hil.{name}.velocity").samples, st.omega_rad_s)
            np.testing.assert_array_equal(m.get(f"hil.{name}.acceleration").samples, st.alpha_rad_s2)
            # stored as the frames carry them: raw integers with their LSB as MDF's conversion
            assert m.get(f"hil.{name}.position", raw=True).samples.dtype == np.int32
        np.testing.assert_array_equal(m.get("hil.truth.theta").samples, run.truth.theta_rad)


def test_import_gives_the_frames_back(exported, tmp_path, capsys):
    path, frames = exported
    back = tmp_path / "back.mcap"
    assert main(["import", str(path), "-o", str(back)]) == 0
    f2 = mcap_io.read_recording(back).frames
    assert len(f2) == len(frames)
    # the frames come back in time order: the file keeps a group per payload width, merged by time as
    # python-can's and asammdf's readers merge them (the recording's last STATUS pages arrive a little
    # out of time order)
    frames = frames.select(np.argsort(frames.t_ns, kind="stable"))
    np.testing.assert_array_equal(f2.id, frames.id)
    np.testing.assert_array_equal(f2.length, frames.length)
    np.testing.assert_array_equal(f2.flags & 7, frames.flags & 7)
    for k in range(0, len(frames), 997):
        assert f2.frame(k).data == frames.frame(k).data
    # receive times through float64 seconds from the file's start: within a microsecond
    assert np.abs(f2.t_ns - frames.t_ns).max() < 1_000
    capsys.readouterr()


def test_deflate_keeps_every_frame_in_a_smaller_file(exported, tmp_path, capsys):
    """--compression deflate: DZ blocks (the default writes DT), the same frames read back."""
    path, frames = exported
    small = tmp_path / "small.mf4"
    assert main(["export", str(REF), "-o", str(small), "--compression", "deflate"]) == 0
    capsys.readouterr()
    assert small.stat().st_size < 0.8 * path.stat().st_size
    plain, deflated = mdf.read_frames(path, *FLAGS, len(frames)), mdf.read_frames(small, *FLAGS, len(frames))
    for a, b in zip(plain, deflated):
        np.testing.assert_array_equal(a, b)
    with MDF(str(small)) as m, MDF(str(path)) as m0:
        np.testing.assert_array_equal(m.get("hil.type3.position").samples, m0.get("hil.type3.position").samples)


def test_compression_is_for_mf4_only(tmp_path, capsys):
    assert main(["export", str(REF), "-o", str(tmp_path / "x.log"), "--compression", "deflate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--compression" in err and not (tmp_path / "x.log").exists()


def test_without_the_extra_it_says_which(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "asammdf", None)
    assert main(["export", str(REF), "-o", str(tmp_path / "x.mf4")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'hil[mdf]'" in err and not (tmp_path / "x.mf4").exists()


def test_a_failed_write_leaves_no_file(monkeypatch, tmp_path, capsys):
    """An error in the writer's thread (a full disk, say) ends the export with it, one line, and
    no partial file; the recording is untouched."""
    def full(self, parts):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(mdf.MF4Writer, "_write_parts", full)
    out = tmp_path / "x.mf4"
    before = REF.stat().st_mtime_ns, REF.stat().st_size
    assert main(["export", str(REF), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert not out.exists() and (REF.stat().st_mtime_ns, REF.stat().st_size) == before


def test_the_command_starts_without_python_can_s_asammdf_and_a_library_import_keeps_it():
    """python-can imports asammdf (and pandas) for MF4 classes of its own, which hil does not use:
    the hil command imports it without them (hil.cli.main.entry), so no command pays for them at
    start, and asammdf still imports where hil.bus.mdf asks for it. A program that imports hil as a
    library keeps python-can's MF4 classes (the test above reads with them)."""
    import subprocess

    command = ("import atexit, importlib, sys; "
               "atexit.register(lambda: print('asammdf' in sys.modules, 'pandas' in sys.modules, "
               "importlib.import_module('hil.bus.mdf').require(), 'asammdf' in sys.modules, file=sys.stderr)); "
               "sys.argv = ['hil', 'protocol', '--json']; from hil.cli.main import entry; entry()")
    out = subprocess.run([sys.executable, "-c", command], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0 and json.loads(out.stdout)["messages"], out.stderr[-500:]
    assert out.stderr.split()[-4:] == ["False", "False", "None", "True"], out.stderr[-500:]
    library = "import hil.protocol.wire, hil.bus.pycan; import can.io.mf4 as m; print(m.asammdf is not None)"
    out = subprocess.run([sys.executable, "-c", library], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.split() == ["True"], out.stderr[-500:]
