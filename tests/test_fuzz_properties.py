"""Property-based tests: whatever the input, the only failure is a one-line UsageError.

Scenario parsing takes arbitrary tables (known and unknown keys, any TOML value type); frame
decoding takes arbitrary ids and payloads.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil import scenario
from hil.errors import UsageError
from hil.protocol import wire

toml_scalars = st.one_of(
    st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.lists(st.floats(-10, 10), max_size=4),
)
KEYS = {
    "scenario": ["name", "duration_s", "sample_rate_hz", "description", "bogus"],
    "trajectory": ["kind", "omega_rad_s", "alpha_rad_s2", "theta0_rad", "t_s", "theta_rad", "step_rad", "ramp_s", "bogus"],
    "resolver": ["amplitude_v", "noise_std_v", "seed", "amplitude_imbalance", "phase_shift_rad", "adc", "bogus"],
    "metrics": ["start_s", "end_s", "settle_pos_rad", "bogus"],
    "detection": ["los_set_v", "los_clear_v", "lot_set_rad", "false_lock_samples", "bogus"],
}
KINDS = st.sampled_from(["constant_speed", "constant_acceleration", "sinusoidal_speed", "speed_reversal", "position_step", "table", "nope"])


@st.composite
def scenario_tables(draw):
    data = {}
    for section, keys in KEYS.items():
        if draw(st.booleans()):
            table = {k: draw(toml_scalars) for k in draw(st.lists(st.sampled_from(keys), max_size=4, unique=True))}
            if section == "trajectory" and draw(st.booleans()):
                table["kind"] = draw(KINDS)
            data[section] = table
    if draw(st.booleans()):
        data["demodulators"] = {
            draw(st.sampled_from(["type2", "type3", "atan", "x"])): {
                k: draw(toml_scalars)
                for k in draw(st.lists(st.sampled_from(["kind", "ripple_db", "omega0_rad_s", "order", "ka_per_s2", "cutoff_hz",
                                                        "normalization", "bogus"]), max_size=3, unique=True))
            }
        }
    if draw(st.booleans()):
        data[draw(st.sampled_from(["unknown", "bench", "faults"]))] = {}
    return data


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario_tables())
def test_scenario_parsing_never_fails_other_than_usage_error(data):
    try:
        s = scenario.from_dict(data)
    except UsageError as e:
        msg = str(e)
        assert msg and "\n" not in msg
    else:
        assert s.duration_s > 0 and s.sample_rate_hz > 0 and s.demodulators


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=64))
def test_frame_decoding_never_raises(frame_id, payload):
    out = wire.decode(frame_id, payload)
    assert out is None or (isinstance(out[0], str) and isinstance(out[1], dict))
    if out is not None:
        assert all(np.isfinite(float(v)) for v in out[1].values())
