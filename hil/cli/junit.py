"""JUnit XML (``--junit FILE``) for the commands whose result is a list of checks: one
``<testcase>`` per check, ``<failure message=...>`` with the reason when it failed, ``<skipped>``
when it was not reached. The layout is the one CI servers read (Jenkins' JUnit plugin, GitLab,
GitHub test reporters): ``<testsuites>`` > ``<testsuite name tests failures errors skipped time
timestamp>`` > ``<testcase classname name time>``; tests/junit.xsd states it and a test validates
every file against it."""

from __future__ import annotations

import datetime
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

from hil.cli.common import output_file


class Case(NamedTuple):
    """One check: ``failure`` is None when it passed, the reason when it failed; ``skipped`` says
    why it was not run."""

    classname: str
    name: str
    failure: str | None = None
    time_s: float = 0.0
    skipped: str | None = None
    output: str = ""  # the check's own account (its reason when it passed), as system-out


def check_output(path) -> Path:
    """The --junit file, checked before any work."""
    return output_file("--junit", path, "an XML file name")


def write(path, suite: str, cases: list[Case], time_s: float = 0.0) -> Path:
    """Write one test suite of ``cases`` to ``path`` (UTF-8, with an XML declaration)."""
    failures = sum(1 for c in cases if c.failure is not None and c.skipped is None)
    skipped = sum(1 for c in cases if c.skipped is not None)
    root = ET.Element("testsuites", name=suite, tests=str(len(cases)), failures=str(failures), errors="0",
                      skipped=str(skipped), time=f"{time_s:.3f}")
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(cases)), failures=str(failures), errors="0",
                       skipped=str(skipped), time=f"{time_s:.3f}",
                       timestamp=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S"))
    for c in cases:
        tc = ET.SubElement(ts, "testcase", classname=c.classname, name=c.name, time=f"{c.time_s:.3f}")
        if c.skipped is not None:
            ET.SubElement(tc, "skipped", message=_one_line(c.skipped))
        elif c.failure is not None:
            f = ET.SubElement(tc, "failure", message=_one_line(c.failure), type="AssertionError")
            f.text = c.failure
        if c.output:
            ET.SubElement(tc, "system-out").text = c.output
    p = Path(path)
    ET.ElementTree(root).write(p, encoding="utf-8", xml_declaration=True)
    return p


def _one_line(text: str) -> str:
    return " ".join(text.split())[:1000]
