"""Scenarios: the TOML files that drive offline runs, the paper reproduction and the live bench
(:mod:`hil.scenario.loader`), and the fault timeline they carry (:mod:`hil.scenario.faults`, applied by :mod:`hil.scenario.inject`)."""

from hil.scenario.loader import (
                                 SCENARIO_DIR,
                                 Scenario,
                                 apply_overrides,
                                 from_dict,
                                 load,
                                 parse_value,
                                 resolve_path,
                                 shipped,
)

__all__ = ["SCENARIO_DIR", "Scenario", "apply_overrides", "from_dict", "load", "parse_value", "resolve_path", "shipped"]
