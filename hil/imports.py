"""How the libraries that touch the world are imported: python-can without the optional modules
it pulls in for features of its own that hil does not use."""

from __future__ import annotations

import contextlib
import sys

#: what python-can imports when it is installed, for python-can's own MF4 reader and writer:
#: asammdf and, through it, pandas (0.85 s and 63 MiB on every command's start, both measured).
#: hil's MDF4 logging is :mod:`hil.bus.mdf`, which imports asammdf itself when it is asked for
#: (the ``mdf`` extra), so python-can's MF4 classes go without it.
NOT_WITH_PYTHON_CAN = ("asammdf",)


@contextlib.contextmanager
def without(*names: str):
    """Inside it, ``import name`` raises ImportError (a library's optional import then takes
    the module as not installed); after it, the module imports as usual. A module imported
    already is left as it is."""
    blocked = [n for n in names if n not in sys.modules]
    for n in blocked:
        sys.modules[n] = None  # the import system's "not found" marker
    try:
        yield
    finally:
        for n in blocked:
            if sys.modules.get(n, 0) is None:
                del sys.modules[n]
