import math

import numpy as np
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
