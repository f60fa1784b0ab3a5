"""What a new bench recording is called and what it carries from the start: tool versions, the
bus, the scenario and its overrides as metadata; the DBC and the scenario file as attachments.
Written first, so a truncated file still explains itself (:class:`hil.recording.mcap_io.Recorder`)."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from hil import __version__
from hil.bus import pycan
from hil.protocol import wire
from hil.recording import mcap_io


def recording_name(scenario_name: str, t_ns: int | None = None) -> str:
    """``UTC-TIME_SCENARIO.mcap`` for a recording started at ``t_ns`` (default: now)."""
    t = time.gmtime((t_ns or time.time_ns()) / 1e9)
    return time.strftime("%Y%m%dT%H%M%SZ", t) + f"_{scenario_name}.mcap"


def recorder_for(path: Path, cfg, scn=None, slots=None, overrides=(), decoded: str = "decimated") -> mcap_io.Recorder:
    """A :class:`~hil.recording.mcap_io.Recorder` for ``path`` carrying the bus ``cfg`` and, when
    given, the scenario (its effective data as JSON: what replay re-runs) and the ESTIMATE slots."""
    meta = {"hil": {"hil": __version__, "python": platform.python_version(), **pycan.versions(), **mcap_io.versions(),
                    "cantools": wire.cantools_version(), "bus": cfg.describe(), "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
    att = {"hil.dbc": ("text/plain", wire.dbc_text())}
    if scn is not None:
        slots = slots or list(scn.demodulators)
        meta["scenario"] = {"name": scn.name, "sample_rate_hz": scn.sample_rate_hz, "duration_s": scn.duration_s,
                            "demodulator_slots": ",".join(f"{k}={n}" for k, n in enumerate(slots)),
                            "overrides": json.dumps(list(overrides)),
                            "data_json": json.dumps(scn.data)}
        att[f"{scn.name}.toml"] = ("application/toml", scn.source_text)
    return mcap_io.Recorder(path, meta, att, decoded=decoded)
