import math
from pathlib import Path

import pytest

from hil.core.resolver import Resolver, sample

FS_HZ = 10e3


@pytest.fixture
def fs():
    return FS_HZ


def clean_samples(trajectory, seconds=1.0, amplitude_v=2.5, fs_hz=FS_HZ, **resolver):
    """Noise-free envelope samples of a trajectory."""
    return sample(Resolver(amplitude_v=amplitude_v, **resolver), trajectory, 0, int(seconds * fs_hz), fs_hz)


def mean_pos_error(samples, est, k0):
    from hil.core.metrics import errors

    pe, ve = errors(samples.theta_rad, samples.omega_rad_s, est.theta_rad, est.omega_rad_s)
    return float(pe[k0:].mean()), float(ve[k0:].mean())


PI = math.pi


def pytest_collection_modifyitems(config, items):
    """vcan-marked tests need SocketCAN's vcan0: where the kernel has none they are skipped here,
    and tests/test_vcan_vm.py runs them inside the vcan VM instead."""
    if Path("/sys/class/net/vcan0").exists():
        return
    skip = pytest.mark.skip(reason="no SocketCAN vcan0 here: tests/test_vcan_vm.py runs the vcan tests inside the VM")
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)


def run_in_netns(script: str, cwd, timeout_s: float = 300) -> None:
    """Run a shell script in a new private network namespace whose lo carries multicast
    (hil.bus.netns.SETUP first): udp_multicast between processes, and nothing on this machine's
    interfaces. Skips where that needs what is not here (root, unshare, ip)."""
    import os
    import shutil
    import subprocess

    from hil.bus.netns import SETUP

    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs root, unshare and ip to create a private network namespace")
    root = str(Path(__file__).resolve().parent.parent)
    subprocess.run(["unshare", "-n", "sh", "-c", f"{SETUP}\n{script}"], cwd=cwd, timeout=timeout_s,
                   env=dict(os.environ, PYTHONPATH=root), start_new_session=True)
