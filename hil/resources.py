"""Where the files the commands read at run time live: the wire contract (``protocols/``), the
board's C (``firmware_stub/``) and the Foxglove layout (``recordings/foxglove-layout.json``); and
the memory a command may hold (:func:`memory_budget_bytes`), the one budget that scenarios and
recordings are both checked against.

They stay at the top of the repository, where the project's layout puts them. A wheel carries
copies inside the package (``hil/_shipped/``, mapped onto those folders in pyproject.toml), so an
installed ``hil`` works from any directory; a checkout (``pip install -e``) reads them in place.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_SHIPPED = _PACKAGE / "_shipped"
_CHECKOUT = _PACKAGE.parent

#: what the wheel ships: name -> folder at the top of the repository
TREES = {"protocols": "protocols", "firmware_stub": "firmware_stub", "layouts": "recordings"}


def tree(name: str) -> Path:
    """The folder ``name`` (a key of :data:`TREES`): the wheel's copy when installed, else the
    checkout's."""
    shipped = _SHIPPED / name
    return shipped if shipped.is_dir() else _CHECKOUT / TREES[name]


def dbc_path() -> Path:
    return tree("protocols") / "hil.dbc"


def firmware_dir() -> Path:
    return tree("firmware_stub")


def foxglove_layout_path() -> Path:
    return tree("layouts") / "foxglove-layout.json"


def checkout() -> Path | None:
    """The repository this package runs from (an editable install), or None (a wheel)."""
    return _CHECKOUT if (_CHECKOUT / "pyproject.toml").is_file() and not _SHIPPED.is_dir() else None


#: share of the machine's memory one command may hold (a scenario's samples, a recording read
#: whole): the rest is for the interpreter, temporaries and everything else on the machine
MAX_RAM_SHARE = 0.5


def memory_budget_bytes() -> int:
    """What reading one recording may hold: half of this machine's memory, or of the memory limit
    of its control group (a container) or of this process (ulimit -v, -d) where that is lower."""
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        ram = 8 << 30
    try:
        import resource  # POSIX only

        for which in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
            soft = resource.getrlimit(which)[0]
            if soft != resource.RLIM_INFINITY:
                ram = min(ram, soft)
    except (ImportError, ValueError, OSError):
        pass
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(limit_file).read_text().strip()
        except OSError:
            continue
        if text.isdigit():  # cgroup v2 says "max" when there is no limit
            ram = min(ram, int(text))
    return int(MAX_RAM_SHARE * ram)
