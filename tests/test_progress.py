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


def test_megabytes_ends_whole_however_small_the_total():
    calls = []
    mb = progress_mod.megabytes(lambda d, t: calls.append((d, t)))
    for done, total in ((0, 1000), (500, 1000), (1000, 1000), (3 << 20, 5 << 20), (5 << 20, 5 << 20)):
        mb(done, total)
    # below a megabyte the bar would otherwise stay at 0 of 1 when the work is done
    assert calls == [(0, 1), (0, 1), (1, 1), (3, 5), (5, 5)]
    assert progress_mod.megabytes(None) is None


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_import_reports_how_far_into_the_file_it_has_read(tmp_path, capsys, monkeypatch, suffix):
    from contextlib import contextmanager

    from hil.bus import pycan
    from hil.bus.interface import Frame
    from hil.cli import import_log
    from hil.cli.main import main

    log = tmp_path / f"big{suffix}"
    pycan.write_log(log, [Frame(0x100 + k % 3, bytes([k & 255]) * 8, False, 1_700_000_000_000_000_000 + k * 100_000)
                          for k in range(20_000)])
    size = log.stat().st_size
    calls = []

    @contextmanager
    def recording_bar(desc, json_output=False, unit="step", stream=None):
        yield None if json_output else (lambda d, t: calls.append((d, t)))

    monkeypatch.setattr(import_log, "progress_bar", recording_bar)
    monkeypatch.setattr(import_log, "megabytes", lambda p: p)  # the bytes themselves, not MB
    assert main(["import", str(log), "-o", str(tmp_path / "a.mcap")]) == 0
    done = [d for d, _ in calls]
    assert {t for _, t in calls} == {size} and calls[-1] == (size, size)
    assert done == sorted(done) and any(0 < d < size for d in done), done[:5]  # it moves on as the file is read
    assert len(calls) >= 20_000 // import_log.BATCH_FRAMES
    calls.clear()
    assert main(["import", str(log), "-o", str(tmp_path / "b.mcap"), "--json"]) == 0
    assert calls == []
    capsys.readouterr()


def test_import_draws_its_bar_on_a_terminal(tmp_path, capsys, monkeypatch):
    import sys

    from hil.bus import pycan
    from hil.bus.interface import Frame
    from hil.cli.main import main

    log = tmp_path / "x.log"
    pycan.write_log(log, [Frame(0x100, bytes(8), False, 1_700_000_000_000_000_000 + k * 100_000) for k in range(2_000)])
    monkeypatch.setattr(progress_mod, "DELAY_S", 0.0)
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["import", str(log), "-o", str(tmp_path / "x.mcap")]) == 0
    assert "import" in tty.getvalue() and "1/1" in tty.getvalue()
    assert capsys.readouterr().out.startswith("2000 frames")
