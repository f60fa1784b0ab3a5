"""Where the files the commands read at run time live: the wire contract (``protocols/``), the
board's C (``firmware_stub/``) and the Foxglove layout (``recordings/foxglove-layout.json``).

They stay at the top of the repository, where the project's layout puts them. A wheel carries
copies inside the package (``hil/_shipped/``, mapped onto those folders in pyproject.toml), so an
installed ``hil`` works from any directory; a checkout (``pip install -e``) reads them in place.
"""

from __future__ import annotations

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
