"""Regression against reference recordings, in the manner of openpilot's process replay.

Each ``recordings/reference/NAME.mcap`` is replayed offline with the configuration it was
recorded with, and the outputs (Table 2 metrics, frame statistics, and the estimates at every
``STRIDE``-th sample) are compared with ``NAME.expected.json`` under the named tolerances below.
When a change to the outputs is intended, ``hil regress --update`` writes the references again
(and the diff of the JSON in the commit shows what changed).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil import resources
from hil.analysis import replay
from hil.analysis.report import compare
from hil.protocol import sequence
from hil.recording import reader as recording

#: the repository's reference recordings (a developer tool: a wheel does not ship them; an installed
#: hil looks in ./recordings/reference)
REFERENCE_DIR = (resources.checkout() or Path(".")) / "recordings" / "reference"
STRIDE = 50
#: named tolerances: what may differ between machines (libm's last bits) and nothing more
TOLERANCES = {
    "theta_rad": 1e-9,  # absolute; the estimates' wire LSB is 1.46e-9 rad
    "omega_rad_s": 1e-6,  # absolute; the wire LSB
    "metrics_rel": 1e-6,  # relative, on every Table 2 metric
}


def outputs(path: Path) -> dict:
    rec, run = recording.load(path)
    res = replay.offline(rec, run)
    scn = rec.scenario()
    out = {"metrics": compare(res.run, scn.window), "frame_stats": run.frame_stats, "identical_to_live": res.identical,
           "estimates": {}}
    for name, s in res.run.estimates.items():
        out["estimates"][name] = {"sample_index": s.sample_index[::STRIDE].tolist(), "theta_rad": s.theta_rad[::STRIDE].tolist(),
                                  "omega_rad_s": s.omega_rad_s[::STRIDE].tolist()}
    return out


def diff(expected: dict, got: dict) -> list[str]:
    """Human-readable differences beyond the tolerances (empty: the outputs match)."""
    problems = []
    for k in sequence.COUNT_KEYS:  # received, processed, lost, duplicated, out_of_order, corrupt, unconfirmed, reordered
        if expected["frame_stats"].get(k) != got["frame_stats"].get(k):
            problems.append(f"frame_stats.{k}: expected {expected['frame_stats'].get(k)}, got {got['frame_stats'].get(k)}")
    for name, m in expected["metrics"].items():
        g = got["metrics"].get(name)
        if g is None:
            problems.append(f"metrics.{name}: missing")
            continue
        for key, v in m.items():
            if isinstance(v, float) and not np.isclose(g[key], v, rtol=TOLERANCES["metrics_rel"], atol=0.0, equal_nan=True):
                problems.append(f"metrics.{name}.{key}: expected {v!r}, got {g[key]!r} (rel. tolerance {TOLERANCES['metrics_rel']})")
    for name, e in expected["estimates"].items():
        g = got["estimates"].get(name)
        if g is None or g["sample_index"] != e["sample_index"]:
            problems.append(f"estimates.{name}: different samples")
            continue
        for key in ("theta_rad", "omega_rad_s"):
            d = np.abs(np.asarray(g[key]) - np.asarray(e[key]))
            if key == "theta_rad":
                d = np.minimum(d, 2 * np.pi - d)
            if d.size and d.max() > TOLERANCES[key]:
                problems.append(f"estimates.{name}.{key}: max deviation {d.max():.3g} > {TOLERANCES[key]}")
    return problems


def references() -> list[Path]:
    return sorted(REFERENCE_DIR.glob("*.mcap"))


def expected_path(path: Path) -> Path:
    return path.with_suffix(".expected.json")


def check(path: Path) -> list[str]:
    return diff(json.loads(expected_path(path).read_text()), outputs(path))


def update(path: Path) -> Path:
    p = expected_path(path)
    p.write_text(json.dumps(outputs(path), indent=1) + "\n")
    return p
