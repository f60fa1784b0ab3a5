"""hil tune on Dask: a 2-worker local cluster (processes) gives exactly the one-machine sweep; many
sources rank by the worst case over them; without the extra, one line naming it."""

import json
import sys

import pytest

from hil import offline, scenario
from hil.analysis import cluster, tune
from hil.cli.main import main
from hil.recording import model as run_mod

AXES = {"omega0_rad_s": [250.0, 300.0, 350.0, 400.0, 450.0], "ripple_db": [0.5, 1.0, 2.0]}  # 15 configurations


@pytest.fixture(scope="module")
def sources():
    out = []
    for name in ("paper-case1", "paper-case2"):
        scn = scenario.load(name, ["scenario.duration_s=0.4", "metrics.start_s=0.1"])
        out.append((scn, tune.source_of(name, run_mod.from_offline(offline.run(scn)), scn.window, scn.detection)))
    return out


def test_many_sources_rank_by_the_worst_case_and_each_row_is_its_sources(sources, monkeypatch):
    monkeypatch.setattr(tune, "SLICE_CONFIGS", 4)  # several tasks per source
    base = sources[0][0].demodulators["type3"]
    both = tune.tune_many([s for _, s in sources], base, AXES, "vel_std", [("pos_peak", "<=", 1.0)])
    alone = [tune.tune_many([s], base, AXES, "vel_std") for _, s in sources]
    assert both["tasks"] == 2 * 4 and both["configurations"] == 15
    for i, row in enumerate(both["rows"]):
        each = [a["rows"][i] for a in alone]
        for m in tune.METRICS:
            assert row[m] == max((r[m] for r in each), key=abs)
        assert row["by_source"] == {s.name: {m: r[m] for m in tune.METRICS} for (_, s), r in zip(sources, each)}
    assert [abs(r["vel_std"]) for r in both["ranked"]] == sorted(abs(r["vel_std"]) for r in both["ranked"])


def test_a_two_worker_local_cluster_gives_the_local_result(sources, monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the workers' numba caches: not the user's
    monkeypatch.setattr(tune, "SLICE_CONFIGS", 4)
    base = sources[0][0].demodulators["type3"]
    local = tune.tune_many([s for _, s in sources], base, AXES, "vel_std")
    with cluster.DaskRunner(workers=2) as runner:
        assert runner.workers_count() == 2
        remote = tune.tune_many([s for _, s in sources], base, AXES, "vel_std", runner=runner)
    assert remote["rows"] == local["rows"]  # bit for bit: each configuration's numbers depend on nothing else
    assert sorted(p.name for p in (tmp_path / "cache" / "hil" / "numba-workers").iterdir()) == ["0", "1"]


def test_without_the_extra_it_says_which_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert main(["tune", "paper-case1", "--grid", "omega0_rad_s=300,400", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'hil[dask]'" in err


def test_the_cli_runs_on_the_cluster(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    args = ["tune", "paper-case1", "paper-case2", "--set", "scenario.duration_s=0.4", "--set", "metrics.start_s=0.1",
            "--grid", "omega0_rad_s=300,400", "--json"]
    assert main(args) == 0
    local = json.loads(capsys.readouterr().out)
    assert main(args + ["--workers", "2"]) == 0
    remote = json.loads(capsys.readouterr().out)
    assert remote["cluster"]["workers"] == 2 and remote["rows"] == local["rows"] and remote["sources"] == ["paper-case1", "paper-case2"]
