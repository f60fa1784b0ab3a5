"""Process replay of the reference recordings against their stored outputs.

If this fails after an intended change, run ``hil regress --update`` and commit the new
``recordings/reference/*.expected.json`` (its diff shows what changed)."""

import copy
import json

import pytest

from hil.analysis import regress

REFS = regress.references()


def test_there_is_a_small_reference_recording():
    assert REFS and all(p.stat().st_size <= 2 * 1024 * 1024 for p in REFS)


@pytest.mark.parametrize("path", REFS, ids=lambda p: p.name)
def test_reference_recording_replays_to_its_stored_outputs(path):
    assert regress.check(path) == []
    expected = json.loads(regress.expected_path(path).read_text())
    assert all(expected["identical_to_live"].values())  # when stored, replay equalled the live run


@pytest.mark.parametrize("path", REFS[:1], ids=lambda p: p.name)
def test_the_check_sees_a_change_beyond_its_tolerances(path):
    expected = json.loads(regress.expected_path(path).read_text())
    got = regress.outputs(path)
    bad = copy.deepcopy(expected)
    name = next(iter(bad["metrics"]))
    bad["metrics"][name]["vel_std"] *= 1 + 10 * regress.TOLERANCES["metrics_rel"]
    bad["estimates"][name]["omega_rad_s"][5] += 10 * regress.TOLERANCES["omega_rad_s"]
    bad["frame_stats"]["lost"] = 1
    problems = regress.diff(bad, got)
    assert any(f"metrics.{name}.vel_std" in p for p in problems)
    assert any(f"estimates.{name}.omega_rad_s" in p for p in problems)
    assert any("frame_stats.lost" in p for p in problems)
    small = copy.deepcopy(expected)
    small["estimates"][name]["theta_rad"][5] += 0.5 * regress.TOLERANCES["theta_rad"]  # within tolerance
    assert regress.diff(small, got) == []
