"""hil report's pieces on an offline run: metrics equal the offline metrics, the figures are real
pictures, the Markdown links them, and long series are decimated without losing an excursion."""

import json

import matplotlib.image
import numpy as np
import pytest

from hil import offline, scenario
from hil.analysis import report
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
