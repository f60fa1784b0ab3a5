"""Progress bars: drawn on a terminal only, never with --json or into a pipe; the analysis code
reports progress through ``progress(done, total)`` and slicing its work for that changes no result."""

import io

import pytest

from hil import offline, scenario
from hil.analysis import tune
from hil.cli import progress as progress_mod
from hil.recording import model as run_mod


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_a_bar_is_drawn_on_a_terminal_and_nowhere_else(monkeypatch):
    monkeypatch.setattr(progress_mod, "DELAY_S", 0.0)
    tty = _Tty()
    with progress_mod.progress_bar("work", stream=tty) as p:
        assert p is not None
        for k in range(1, 5):
            p(k, 4)
    assert "work" in tty.getvalue() and "4/4" in tty.getvalue()
    for json_output, stream in ((True, _Tty()), (False, io.StringIO())):  # --json, or not a terminal
        with progress_mod.progress_bar("work", json_output, stream=stream) as p:
            assert p is None
        assert stream.getvalue() == ""


@pytest.fixture(scope="module")
def short_run():
    scn = scenario.load("paper-case1", ["scenario.duration_s=0.3", "metrics.start_s=0.1"])
    return scn, run_mod.from_offline(offline.run(scn))


def test_tune_reports_each_slice_and_slicing_changes_no_number(short_run, monkeypatch):
    scn, run = short_run
    axes = {"omega0_rad_s": [200 + 20 * k for k in range(7)], "ripple_db": [0.5, 1.0]}  # 14 configurations
    whole = tune.tune(run, scn.demodulators["type3"], axes, scn.window)
    monkeypatch.setattr(tune, "SLICE_CONFIGS", 4)
    calls = []
    sliced = tune.tune(run, scn.demodulators["type3"], axes, scn.window, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(4, 14), (8, 14), (12, 14), (14, 14)]
    assert sliced["rows"] == whole["rows"]


def test_paper_reports_each_run_and_the_inference():
    from hil.analysis import paper

    calls = []
    r = paper.reproduce(lambda d, t: calls.append((d, t)))
    n = paper.REPRODUCE_STEPS
    assert calls == [(k, n) for k in range(1, n + 1)] and r["table2"]
