"""Run the SocketCAN-marked tests where SocketCAN exists.

This machine's kernel has no CAN support. When the project's sibling ``../shared/vm/vcan-vm.sh`` is
there (and we are root), this test boots its small VM, whose kernel has vcan0 and vcan1, and runs
``pytest -m vcan`` inside it with this very interpreter and checkout. Where the kernel has vcan
itself, the vcan tests run directly and this wrapper is skipped.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VM = ROOT.parent / "shared" / "vm" / "vcan-vm.sh"


def _host_has_vcan() -> bool:
    return Path("/sys/class/net/vcan0").exists()


@pytest.mark.skipif(_host_has_vcan(), reason="vcan0 exists here: the vcan tests run directly")
@pytest.mark.skipif(not VM.exists(), reason=f"no {VM} to run SocketCAN tests in")
@pytest.mark.skipif(os.geteuid() != 0, reason="vcan-vm.sh needs root")
def test_socketcan_tests_pass_inside_the_vcan_vm():
    # Only the files that hold vcan tests: Python in the emulated VM is 15-20x slower, so
    # collecting (importing) the whole suite there would cost minutes.
    here = Path(__file__).name
    files = sorted(str(p) for p in (ROOT / "tests").glob("test_*.py") if p.name != here and "mark.vcan" in p.read_text())
    assert files, "no vcan-marked tests found"
    # the emulated guest starts Python 15-20x slower, and four processes importing numpy, scipy,
    # python-can (which imports asammdf where it is installed) and cantools at once share its two
    # CPUs: the bench's start-up alone measured 280 s on a quiet host; a loaded host is slower still
    cmd = [str(VM), "--timeout", "1800", "--", sys.executable, "-m", "pytest", "-m", "vcan", "-q", "-p", "no:cacheprovider",
           "-o", "addopts=", *files]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1900)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    # pytest's closing line (the console may end lines with \r alone): at least one SocketCAN test
    # really ran, and none failed or errored
    summary = [line for line in out.splitlines() if re.search(r"\d+ passed", line)]
    assert summary and int(re.search(r"(\d+) passed", summary[-1]).group(1)) > 0, out[-2000:]
    assert "failed" not in summary[-1] and "error" not in summary[-1], out[-2000:]
