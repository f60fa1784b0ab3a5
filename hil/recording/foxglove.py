"""A Foxglove layout that opens a bench recording with the useful plots ready.

Generated from the DBC's message and signal names (so it cannot drift from the wire) and checked
in as recordings/foxglove-layout.json; :func:`write` writes it again (a test fails when the
checked-in copy is stale). Import it in Foxglove with Layouts > Import from file.
"""

from __future__ import annotations

import json
from pathlib import Path

from hil import resources
from hil.protocol import wire

LAYOUT_PATH = resources.foxglove_layout_path()
DEFAULT_SLOTS = ("type2", "type3", "atan")  # the shipped scenarios' [demodulators] order


def _plot(title: str, paths: list[tuple[str, str]]) -> dict:
    return {
        "title": title,
        "paths": [{"value": f"/can/{msg}.{sig}", "enabled": True, "timestampMethod": "receiveTime", "label": label}
                  for (msg, sig), label in paths],
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "isSynced": True,
        "xAxisVal": "timestamp",
    }


def signal_paths(layout: dict) -> list[str]:
    """Every ``/can/MESSAGE.SIGNAL`` path the layout plots."""
    return [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]


def build(slots=DEFAULT_SLOTS) -> dict:
    est = [(wire.estimate_name(i), name) for i, name in enumerate(slots)]
    panels = {
        "Plot!position": _plot("Position (rad): truth and estimates",
                               [(("TRUTH", "TruthTheta0"), "truth")] + [((m, "EstPosition0"), n) for m, n in est]),
        "Plot!velocity": _plot("Velocity (rad/s): truth and estimates",
                               [(("TRUTH", "TruthOmega0"), "truth")] + [((m, "EstVelocity0"), n) for m, n in est]),
        "Plot!envelope": _plot("Envelope samples (V)", [(("ENVELOPE", "Sin0"), "sin"), (("ENVELOPE", "Cos0"), "cos")]),
        "Plot!health": _plot("Demodulator status flags and bench state",
                             [((m, "EstStatus"), f"{n} status") for m, n in est]
                             + [((wire.heartbeat_name("SIM"), "HbState"), "sim state"), ((wire.heartbeat_name("DEMOD"), "HbState"), "demod state")]),
        "RawMessages!heartbeat": {"topicPath": f"/can/{wire.heartbeat_name('DEMOD')}", "diffEnabled": False, "expansion": "all"},
    }
    layout = {
        "first": {"first": "Plot!position", "second": "Plot!velocity", "direction": "column", "splitPercentage": 50},
        "second": {"first": "Plot!envelope", "second": {"first": "Plot!health", "second": "RawMessages!heartbeat",
                                                        "direction": "column", "splitPercentage": 60},
                   "direction": "column", "splitPercentage": 40},
        "direction": "row",
        "splitPercentage": 65,
    }
    return {"configById": panels, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1}, "layout": layout}


def text(slots=DEFAULT_SLOTS) -> str:
    return json.dumps(build(slots), indent=2) + "\n"


def write(path: Path = LAYOUT_PATH, slots=DEFAULT_SLOTS) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text(slots))
    return path
