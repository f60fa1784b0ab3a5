"""hil report's pieces on an offline run: metrics equal the offline metrics, the figures are real
pictures, the Markdown links them, and long series are decimated without losing an excursion."""

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hil import offline, scenario
from hil.analysis import forking, report
from hil.recording import model as run


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    r = offline.run(scenario.load("paper-case2"))
    out = tmp_path_factory.mktemp("report")
    return r, out, report.write(run.from_offline(r), out, r.scenario.window)


def test_metrics_are_the_offline_metrics(written):
    r, _, s = written
    assert s["metrics"] == r.metrics_dict()


def test_figures_and_markdown(written):
    _, out, s = written
    md = (out / "summary.md").read_text()
    for key in ("errors", "estimates", "histograms"):
        img = matplotlib.image.imread(s["files"][key])
        assert img.shape[0] > 300 and img[..., :3].std() > 0.05
        assert f"]({key}.png)" in md
    assert json.loads((out / "summary.json").read_text())["metrics"] == s["metrics"]
    assert f"{s['metrics']['type3']['vel_std']:.4g}" in md


def test_minmax_envelope_keeps_every_extreme():
    t = np.arange(1_000_000) / 1e4
    y = np.random.default_rng(0).standard_normal(t.size)
    y[123_457] = 50.0
    tt, lo, hi = report.minmax_envelope(t, y, columns=1000)
    assert tt.size == 1000 and hi.max() == 50.0 and lo.min() == y.min()
    short = report.minmax_envelope(t[:100], y[:100])
    assert short[1] is short[2]  # short series come back as they are


def test_latency_summary():
    lat = report.latency_summary(np.arange(1, 1001) * 1000)  # 1..1000 us
    assert lat["count"] == 1000 and lat["p50_us"] == pytest.approx(500.5) and lat["max_us"] == 1000.0
    assert report.latency_summary(None) == {"count": 0}


@pytest.mark.parametrize("dtype", [np.int32, np.int64])
def test_latency_percentiles_of_the_integers_are_numpy_s_of_the_microseconds(dtype):
    """The percentiles are taken on a copy of the integer nanoseconds (half the memory of a float
    copy as int32): numpy's of the float microseconds, to the last bits of the interpolation
    (1e-12 relative), and the caller's array is left as it was."""
    rng = np.random.default_rng(7)
    ns = rng.integers(100_000, 3_000_000, 100_001).astype(dtype)
    before = ns.copy()
    got = report.latency_summary(ns)
    want = np.percentile(ns / 1e3, [50, 99, 99.9])
    assert [got["p50_us"], got["p99_us"], got["p999_us"]] == pytest.approx(want.tolist(), rel=1e-12)
    assert got["max_us"] == ns.max() / 1e3 and np.array_equal(ns, before)


def test_figures_drawn_by_two_processes_are_the_figures_drawn_by_one(tmp_path, monkeypatch):
    """The report's figures are split over a forked child and this process: each file is the one
    a single process draws, byte for byte (Agg and PNG are deterministic), under its own name."""
    r = offline.run(scenario.load("paper-case2", ["scenario.duration_s=0.6"]))
    rn = run.from_offline(r)
    calls = []
    real = forking.forked
    monkeypatch.setattr(forking, "forked", lambda fn, jobs, meanwhile=None: calls.append(len(jobs)) or real(fn, jobs, meanwhile))
    monkeypatch.setattr(forking, "WORKERS", 2)
    two = report.figures(rn, tmp_path / "two", r.scenario.window)
    monkeypatch.setattr(forking, "WORKERS", 1)
    one = report.figures(rn, tmp_path / "one", r.scenario.window)
    assert calls == [2]  # forked once, with two processes' shares; one process: not forked
    assert list(two) == list(one) == ["errors", "estimates", "histograms", "spectra"]
    for key in one:
        assert two[key] == tmp_path / "two" / f"{key}.png"
        assert two[key].read_bytes() == one[key].read_bytes(), key


class _Unpicklable(Exception):
    def __reduce__(self):
        raise TypeError("not this one")


def _raise_unpicklable(x):
    raise _Unpicklable(f"no pickle for {x}")


def test_a_forked_worker_s_exception_is_raised_here_and_no_child_is_left():
    """forking.forked: the first job here, the others in children, results in order; a child's
    exception is raised here as it was (one that does not pickle: a RuntimeError with its type and
    message), and no child outlives the call."""
    import multiprocessing

    assert forking.forked(pow, [(2, 3), (3, 2), (5, 1)]) == [8, 9, 5]
    with pytest.raises(ZeroDivisionError, match="by zero"):
        forking.forked(divmod, [(1, 1), (1, 0)])
    with pytest.raises(RuntimeError, match=r"_Unpicklable: no pickle for 2"):
        forking.forked(lambda x: x if x == 1 else _raise_unpicklable(x), [(1,), (2,)])
    assert multiprocessing.active_children() == []


def test_a_full_disk_while_the_forked_child_draws_is_the_one_line_error(tmp_path, monkeypatch, capsys):
    """A figure the forked child cannot write (here: the disk full as it draws the estimates)
    reaches hil report's error handling as the OSError it was: one line, exit 1, no traceback."""
    import errno
    import os

    from hil.cli import main as main_mod

    def full(plt, path, data, window):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setitem(report._DRAW, "estimates", full)  # drawn by the child: the second of the four
    monkeypatch.setattr(forking, "WORKERS", 2)
    rec = Path(__file__).resolve().parent.parent / "recordings" / "reference" / "paper-case2.mcap"
    assert main_mod.main(["report", str(rec), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: the system refused a write" in err and os.strerror(errno.ENOSPC) in err


def test_no_fork_here_draws_every_figure_in_this_process(tmp_path, monkeypatch):
    """Where the platform has no fork, forked says so (None) and the report draws them all here."""
    import multiprocessing

    def no_fork(method=None):
        raise ValueError(f"cannot find context for {method!r}")

    monkeypatch.setattr(multiprocessing, "get_context", no_fork)
    assert forking.forked(pow, [(2, 3), (3, 2)]) is None
    monkeypatch.setattr(forking, "WORKERS", 2)
    r = offline.run(scenario.load("paper-case2", ["scenario.duration_s=0.6"]))
    paths = report.figures(run.from_offline(r), tmp_path, r.scenario.window)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{k}.png" for k in paths) and len(paths) == 4
