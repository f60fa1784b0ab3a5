"""Bus statistics measured from recorded frames (hil.protocol.busload.measured): the bits each frame
costs are hil protocol's worst case, frame by frame; on a default bench run the measured load of
each stream is within 1 % of the load hil protocol budgets for it; jitter and error frames are
counted from the recording."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.bus.netns import netns_available
from hil.live import bench
from hil.protocol import busload, wire
from hil.recording import framebatch, mcap_io

ROOT = Path(__file__).resolve().parent.parent


def test_vectorised_bits_are_hil_protocol_s():
    for n in range(9):
        nom, dat = busload.frame_bits([n, n], [False, False], [False, True])
        assert nom.tolist() == [busload.classic_frame_bits(n), busload.classic_frame_bits(n, True)] and dat.tolist() == [0, 0]
    for n in busload.FD_DLC_BYTES:
        nom, dat = busload.frame_bits([n], [True], [False])
        assert (int(nom[0]), int(dat[0])) == busload.fd_frame_bits(n)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """A default bench run as ``hil bench`` makes it here: the three nodes as processes in a private
    network namespace (the in-process fallback where none can be made). The measured rates are
    over the recording's span, so they hold the simulator's pacing: the processes keep 10 kHz to a
    few ms over the run (under 1 % of 2 s), where one process on this shared machine was measured
    90 ms late at its p99 (docs/live-bench.md)."""
    out_dir = tmp_path_factory.mktemp("rec")
    ok, _why = netns_available()
    if ok:
        r = subprocess.run([sys.executable, "-m", "hil", "bench", "--netns", "--json", "--out-dir", str(out_dir),
                            "--set", "scenario.duration_s=2", "--ready-timeout", "180"],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        out = json.loads(r.stdout)
    else:
        out = bench.run(bench.BenchOptions(overrides=["scenario.duration_s=2"], out_dir=out_dir))
    return out, mcap_io.read_recording(out["recording"]).frames


def test_measured_load_is_within_one_percent_of_the_budget(default_run):
    out, f = default_run
    m = busload.measured(f.t_ns, f.id, f.length, (f.flags & framebatch.FLAG_FD) != 0, (f.flags & framebatch.FLAG_EXTENDED) != 0,
                         (f.flags & framebatch.FLAG_ERROR) != 0, 1e6, 5e6, wire.bench_internal_ids())
    budget = {r.name: r.load(1e6, 5e6) for r in busload.stream_loads(out["sample_rate_hz"], len(out["slots"]))}
    names = [wire.ENVELOPE, wire.TRUTH] + [wire.estimate_name(k) for k in range(len(out["slots"]))]
    for name in names:
        got = m["by_id"][f"0x{wire.frame_id(name):03x}"]["load"]
        # the run starts and ends within its span: the rate over the span is the budget's up to a
        # frame or two in 10 000, well under 1 %
        assert got == pytest.approx(budget[name], rel=0.01), name
    env = m["by_id"][f"0x{wire.frame_id(wire.ENVELOPE):03x}"]
    assert env["rate_hz"] == pytest.approx(out["sample_rate_hz"] / 2, rel=0.01)
    assert env["period_median_s"] > 0 and env["jitter_max_s"] >= env["jitter_p99_s"] >= 0
    assert set(m["channels"]) == {"board-facing", "bench-internal"} and m["error_frames"] == 0


def test_error_frames_and_state_changes_are_counted():
    t = np.arange(6, dtype=np.int64) * 1_000_000
    ids = np.array([0x100, 0x004, 0x100, 0x040, 0x100, 0x100])  # error frames: CRTL (warning), then bus-off
    err = np.array([False, True, False, True, False, False])
    m = busload.measured(t, ids, np.full(6, 8), np.zeros(6, bool), np.zeros(6, bool), err, 1e6, 1e6)
    assert (m["error_frames"], m["state_changes"], m["bus_off"]) == (2, 2, 1)
    assert m["by_id"]["0x100"]["frames"] == 4


def test_hil_info_streams_the_same_figures(default_run, monkeypatch):
    """hil info measures batch by batch (any length of recording): the same numbers as at once."""
    from hil.cli import common, info

    out, f = default_run
    whole = busload.measured(f.t_ns, f.id, f.length, (f.flags & framebatch.FLAG_FD) != 0, (f.flags & framebatch.FLAG_EXTENDED) != 0,
                             (f.flags & framebatch.FLAG_ERROR) != 0, 1e6, 5e6, wire.bench_internal_ids())
    streamed = info.info(out["recording"])["bus"]
    assert streamed["by_id"].keys() == whole["by_id"].keys()
    for k, row in whole["by_id"].items():
        for key, v in row.items():
            # the same histograms, merged in other places: equal but for the sums' rounding
            assert streamed["by_id"][k][key] == (v if v is None else pytest.approx(v, rel=1e-6, abs=1e-6)), (k, key)
    for name, c in whole["channels"].items():
        assert streamed["channels"][name]["frames"] == c["frames"]
        assert streamed["channels"][name]["load"] == pytest.approx(c["load"], rel=1e-9)
    # beside each stream, the DBC's budget for the run the recording says it was
    budget = {f"0x{r.frame_id:03x}": r for r in busload.stream_loads(out["sample_rate_hz"], len(out["slots"]))}
    for k, row in streamed["by_id"].items():
        if k in budget:
            assert row["budget_rate_hz"] == budget[k].frames_per_s and row["budget_load"] == pytest.approx(budget[k].load(1e6, 5e6))
        else:
            assert "budget_rate_hz" not in row, k  # no budget for a stream the DBC's bench run does not have
    env = streamed["by_id"][f"0x{wire.frame_id(wire.ENVELOPE):03x}"]
    assert env["rate_hz"] == pytest.approx(env["budget_rate_hz"], rel=0.01)
    assert all("budget_load" in c for c in streamed["channels"].values())
    text = common.bus_text(streamed)
    assert "ENVELOPE" in text and "error frames 0" in text and "budget" in text


def test_hil_report_measures_the_bus_as_hil_info_does(default_run, tmp_path):
    """The report reads the recording once and measures every frame on the way: the same figures
    as hil info, in its JSON and its summary.md."""
    from hil.analysis import report
    from hil.cli import info
    from hil.recording import reader

    out, _f = default_run
    _rec, run = reader.load(out["recording"], bus_bitrates=(1e6, 5e6))
    assert run.bus == info.info(out["recording"])["bus"]
    s = report.write(run, tmp_path, report.metrics_mod.Window(start_s=0.5))
    assert s["bus"] == run.bus
    md = (tmp_path / "summary.md").read_text()
    assert "## The bus, measured" in md and "| ENVELOPE |" in md
    assert reader.load(out["recording"])[1].bus is None  # only when asked


def _intervals(d: np.ndarray, parts: int = 3) -> busload.Intervals:
    """``d`` (integer ns) as MeasuredBus.merge gives it to an id's histogram: a chunk's
    distinct values at a time."""
    iv = busload.Intervals()
    for piece in np.array_split(d, parts):
        iv.add(*np.unique(piece, return_counts=True))
    return iv


@pytest.mark.parametrize("n", [2, 3, 10, 1001, 300_001])
def test_period_figures_from_the_histogram_equal_numpy_s_on_every_interval(n):
    """The per-id period figures, from the histogram of integer-nanosecond intervals, against
    numpy's median, percentile and std of every interval in float64. The median and the
    percentile are order statistics of the same integers (interpolated as numpy does): 1e-12
    relative; the std is summed over distinct values instead of over every one: 1e-9."""
    rng = np.random.default_rng(n)
    d = 200_000 + np.rint(rng.normal(0, 1000, n)).astype(np.int64)
    d[: n // 50] += 10**8  # a few gaps: the jitter's tail
    x = d.astype(np.float64)
    med = float(np.median(x))
    dev = np.abs(x - med)
    got = busload._period_stats(_intervals(d))
    assert got["period_median_s"] == pytest.approx(med / 1e9, rel=1e-12)
    assert got["jitter_p99_s"] == pytest.approx(float(np.percentile(dev, 99)) / 1e9, rel=1e-12)
    assert got["jitter_max_s"] == pytest.approx(float(dev.max()) / 1e9, rel=1e-12)
    assert got["period_std_s"] == pytest.approx(float(x.std()) / 1e9, rel=1e-9)
    assert got["period_resolution_s"] == 1e-9


def test_an_hour_of_one_stream_is_held_in_a_few_distinct_values():
    """18 M intervals of a stream whose times jitter by up to a microsecond (an hour's ENVELOPE
    frames) are held as at most 2001 values and their counts, not one value a frame."""
    rng = np.random.default_rng(3)
    iv = busload.Intervals()
    for _ in range(18):
        iv.add(*np.unique(200_000 + rng.integers(-1000, 1001, 10**6), return_counts=True))
    iv.merge()
    assert iv.values.size <= 2001 and int(iv.counts.sum()) == 18 * 10**6 and iv.shift == 0


def test_a_histogram_past_its_budget_gives_up_resolution_and_says_so(monkeypatch):
    """Past INTERVAL_VALUES distinct values the bins are merged in pairs: the figures are then
    numpy's to within the bin width the row reports (and no more distinct values are held)."""
    monkeypatch.setattr(busload, "INTERVAL_VALUES", 64)
    rng = np.random.default_rng(5)
    d = 200_000 + rng.integers(-5000, 5001, 20_000)
    iv = _intervals(d, 7)
    got = busload._period_stats(iv)
    width_s = got["period_resolution_s"]
    assert iv.values.size <= 64 and width_s == 2**iv.shift * 1e-9 and width_s >= 10_001 / 64 * 1e-9
    x = d.astype(np.float64)
    med = float(np.median(x))
    assert abs(got["period_median_s"] - med / 1e9) <= width_s
    assert abs(got["jitter_p99_s"] - float(np.percentile(np.abs(x - med), 99)) / 1e9) <= 2 * width_s
    assert abs(got["period_std_s"] - float(x.std()) / 1e9) <= width_s


def test_the_result_is_the_same_when_asked_again_and_ends_the_measuring():
    m = busload.MeasuredBus(1e6, 5e6)
    t = np.arange(0, 50) * 200_000 + 10**18
    m.add(t, np.full(50, 0x100), np.full(50, 8), np.zeros(50, bool), np.zeros(50, bool), np.zeros(50, bool))
    first = m.result()
    assert first["by_id"]["0x100"]["period_median_s"] == pytest.approx(2e-4) and m.result() == first
    with pytest.raises(RuntimeError, match="after its result"):
        m.add(t + 10**10, np.full(50, 0x100), np.full(50, 8), np.zeros(50, bool), np.zeros(50, bool), np.zeros(50, bool))


def _chunk_fields(c: busload.Chunk) -> tuple:
    return (c.t_min, c.t_max, c.error_frames, c.state_changes, c.bus_off, c.channels,
            [(i, n, busy, first, last, v.tolist(), k.tolist()) for i, n, busy, first, last, v, k in c.ids])


@pytest.mark.parametrize("late", [False, True])
def test_the_compiled_grouping_by_id_is_numpy_s_bit_for_bit(late, monkeypatch):
    """Standard ids are grouped by a compiled counting sort (kernels.by_id); it gives what the
    argsort path gives, to the bit: the bus seconds of each id summed by the same reduceat, the
    inter-arrival nanoseconds the same differences. A frame received after a later one of its id
    (``late``) leaves the compiled path for numpy's, which sorts that id's times."""
    rng = np.random.default_rng(11)
    n = 5000
    ids = rng.choice([0x100, 0x180, 0x200, 0x201, 0x7FF, 0x010], n)
    t = np.cumsum(rng.integers(1, 200_000, n)) + 1_700_000_000_000_000_000
    if late:
        t[[100, 101]] = t[[101, 100]]
        ids[101] = ids[100]
    length = rng.integers(0, 65, n).astype(np.uint8)
    fd, ext = rng.random(n) < 0.5, rng.random(n) < 0.1
    internal = np.array([0x200, 0x201], np.int64)
    err = np.zeros(n, bool)
    err[::997] = True
    got = busload.measure_chunk(t, ids, length, fd, ext, err, 1e6, 5e6, internal)
    monkeypatch.setattr(busload, "_GROUPED_IDS", 0)  # every id past the compiled grouping: numpy's argsort path
    want = busload.measure_chunk(t, ids, length, fd, ext, err, 1e6, 5e6, internal)
    assert _chunk_fields(got) == _chunk_fields(want)
    assert len(got.ids) == 6 and got.error_frames == err.sum()
