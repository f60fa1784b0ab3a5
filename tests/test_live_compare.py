"""The live-vs-offline comparison's metric equality: NaN (a metric undefined in both, such as a
settling time that never came) equals NaN; any other difference is a difference."""

import math

from hil.live.compare import same_values


def test_nan_in_both_is_the_same_and_anything_else_is_not():
    a = {"type3": {"settling_s": math.nan, "pos_rms": 1e-3, "peaks": [1.0, math.nan]}}
    assert same_values(a, {"type3": {"settling_s": math.nan, "pos_rms": 1e-3, "peaks": [1.0, math.nan]}})
    # two NaNs computed apart (not the one math.nan object, which == short-cuts by identity)
    b = {"type3": {"settling_s": float("nan"), "pos_rms": 1e-3, "peaks": [1.0, float("nan")]}}
    assert a != b and same_values(a, b)
    assert not same_values(a, {"type3": {"settling_s": 0.5, "pos_rms": 1e-3, "peaks": [1.0, math.nan]}})
    assert not same_values(a, {"type3": {"settling_s": math.nan, "pos_rms": 1.0000001e-3, "peaks": [1.0, math.nan]}})
    assert not same_values(a, {"type3": {"settling_s": math.nan, "pos_rms": 1e-3}})
    assert not same_values(a, {"type3": {"settling_s": math.nan, "pos_rms": 1e-3, "peaks": [1.0]}})
    assert not same_values({"x": math.nan}, {"x": None})
