"""JUnit XML from hil conformance and hil regress: every file validates against tests/junit.xsd
(the layout CI servers read), one test case per check, a failing check's reason in its failure."""

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import xmlschema
from test_conformance import run_suite  # the suite against the stand-in board on made-up time

from hil.board.standin import BoardFaults
from hil.cli import conformance as conformance_cli
from hil.cli import junit
from hil.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = xmlschema.XMLSchema(str(Path(__file__).with_name("junit.xsd")))


def _cases(path):
    root = ET.parse(path).getroot()
    return {tc.get("name"): tc for tc in root.iter("testcase")}, root


def test_the_schema_refuses_what_ci_servers_refuse(tmp_path):
    """So that validating means something: a case without a name, or a negative count, fails."""
    good = junit.write(tmp_path / "good.xml", "s", [junit.Case("c", "ok"), junit.Case("c", "bad", failure="why\nsecond line"),
                                                  junit.Case("c", "later", skipped="not reached")])
    SCHEMA.validate(str(good))
    cases, root = _cases(good)
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("skipped")) == ("3", "1", "1")
    f = cases["bad"].find("failure")
    assert f.get("message") == "why second line" and f.text == "why\nsecond line"
    assert cases["later"].find("skipped") is not None and cases["ok"].find("failure") is None
    text = good.read_text()
    for broken in (text.replace(' name="ok"', ""), text.replace('tests="3"', 'tests="-3"')):
        assert not SCHEMA.is_valid(broken)


def test_a_broken_board_gives_a_failing_case_with_its_reason(tmp_path):
    report = run_suite(BoardFaults(rate_factor=0.9))
    path = junit.write(tmp_path / "c.xml", "hil conformance BOARD", conformance_cli.junit_cases(report, "BOARD"))
    SCHEMA.validate(str(path))
    cases, _ = _cases(path)
    assert set(cases) == set(report.checks)
    failing = {n for n, tc in cases.items() if tc.find("failure") is not None}
    assert failing == {n for n, c in report.checks.items() if c.passed is False} and "sample_rate" in failing
    msg = cases["sample_rate"].find("failure").get("message")
    assert "against a configured 10000 Hz" in msg
    assert cases["heartbeat"].find("failure") is None


def test_a_passing_board_gives_no_failure(tmp_path):
    report = run_suite()
    path = junit.write(tmp_path / "c.xml", "hil conformance BOARD", conformance_cli.junit_cases(report, "BOARD"))
    SCHEMA.validate(str(path))
    cases, root = _cases(path)
    assert root.find("testsuite").get("failures") == "0" and len(cases) == len(report.checks)


@pytest.fixture
def reference_dir(tmp_path, monkeypatch):
    from hil.analysis import regress

    d = tmp_path / "reference"
    shutil.copytree(ROOT / "recordings" / "reference", d)
    monkeypatch.setattr(regress, "REFERENCE_DIR", d)
    return d


def test_regress_writes_one_case_per_reference_and_fails_on_a_difference(reference_dir, tmp_path, capsys):
    out = tmp_path / "r.xml"
    assert main(["regress", "--junit", str(out)]) == 0
    SCHEMA.validate(str(out))
    cases, _ = _cases(out)
    assert set(cases) == {p.name for p in reference_dir.glob("*.mcap")}
    assert all(tc.find("failure") is None for tc in cases.values())
    # a stored output moved: the case fails and says which value
    exp = next(reference_dir.glob("*.expected.json"))
    text = exp.read_text()
    key = '"pos_std": '
    i = text.index(key) + len(key)
    j = min(k for k in (text.index(",", i), text.index("\n", i)) if k > 0)
    exp.write_text(text[:i] + "1.0" + text[j:])
    assert main(["regress", "--junit", str(out)]) == 1
    SCHEMA.validate(str(out))
    cases, _ = _cases(out)
    failed = [tc for tc in cases.values() if tc.find("failure") is not None]
    assert len(failed) == 1 and "pos_std" in failed[0].find("failure").get("message")
    capsys.readouterr()


def test_junit_output_is_checked_before_any_work(tmp_path, capsys):
    assert main(["regress", "--junit", str(tmp_path / "missing" / "r.xml")]) == 2
    assert "--junit: expected a file in an existing directory" in capsys.readouterr().err


def test_hil_conformance_junit_flag_writes_the_suites_checks(tmp_path, monkeypatch, capsys):
    """The flag's wiring: the report the suite returns (here a broken stand-in's) becomes the file."""
    from hil.board import conformance

    report = run_suite(BoardFaults(skip_every=40))
    monkeypatch.setattr(conformance, "run", lambda open_bus, clock, opts: report)
    out = tmp_path / "c.xml"
    assert main(["conformance", "-i", "virtual", "--junit", str(out)]) == 1
    SCHEMA.validate(str(out))
    cases, root = _cases(out)
    assert root.find("testsuite").get("name") == "hil conformance BOARD"
    assert "EnvCounter jumped by 2" in cases["counter"].find("failure").get("message")
    capsys.readouterr()


def test_faults_matrix_junit_has_a_case_per_fault_and_check(tmp_path, monkeypatch, capsys):
    from hil.analysis import faultmatrix

    out = tmp_path / "f.xml"
    assert main(["faults", "matrix", "--case", "duplicate", "--case", "signal_loss", "--junit", str(out), "--json"]) == 0
    SCHEMA.validate(str(out))
    cases = {(tc.get("classname"), tc.get("name")): tc for tc in ET.parse(out).getroot().iter("testcase")}
    assert set(cases) == {(f"hil.faults.{c}", n) for c in ("duplicate", "signal_loss")
                          for n in ("detected", "recording complete", "node = report")}
    assert all(tc.find("failure") is None for tc in cases.values())
    capsys.readouterr()
    # a row that lost frames: its check fails with the reason, and the command exits 1
    real = faultmatrix.run_case

    def leaky(*a, **k):
        row = real(*a, **k)
        return row | {"data_lost": 3, "ids_not_recorded": {"0x100": 3}}

    monkeypatch.setattr(faultmatrix, "run_case", leaky)
    assert main(["faults", "matrix", "--case", "duplicate", "--junit", str(out)]) == 1
    SCHEMA.validate(str(out))
    tc = {tc.get("name"): tc for tc in ET.parse(out).getroot().iter("testcase")}
    assert "3 of" in tc["recording complete"].find("failure").get("message") and tc["detected"].find("failure") is None
    assert "error: faults matrix: duplicate: recording complete: 3 of" in capsys.readouterr().err
