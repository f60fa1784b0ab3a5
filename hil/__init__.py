"""hil: a resolver-to-digital hardware-in-the-loop bench over CAN.

The signal-processing core lives in :mod:`hil.core` (pure numpy/scipy/numba: no CAN, no files,
no wall clock). Everything else - scenarios, the paper reproduction, the command line - calls it.
"""

__version__ = "0.1.0"
