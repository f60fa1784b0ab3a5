"""Build the board-side C (firmware_stub/) for this machine and load it with ctypes.

The C in firmware_stub/src (portable board code), firmware_stub/generated (pack/unpack generated
from the DBC) and firmware_stub/host (the host HAL) is compiled with the system C compiler into one
shared library under firmware_stub/build/. The library's name carries a hash of every source, header
and compiler flag, so a changed source rebuilds and an unchanged one is loaded as it is: no hand
steps, the first import in a test run builds it (about a second).

A second build, ``c28x_model=True``, compiles the same sources with ``host/c28x_model.h`` forced
in front of each (``-include``): the 8-bit types become 16 bits wide, as on the TMS320C28x (16-bit
char, no 8-bit type, C2000Ware's uint8_t is 16 bits), so code that relies on 8-bit wrap-around or
counts uint8_t elements as chars breaks here as it would on the part. It is hashed apart
(``libhil_firmware-c28x-<hash>.so``); the host HAL converts its wide "bytes" to real ones at the
ctypes boundary, so Python sees the same frames from both.

``CC`` in the environment picks the compiler (default ``cc``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from hil import resources
from hil.errors import HilError
from hil.protocol.wire import DBC_PATH

log = logging.getLogger(__name__)

FIRMWARE_DIR = resources.firmware_dir()
SOURCE_DIRS = ("src", "generated", "host")
INCLUDE_DIRS = ("include", "generated", "host")
#: C99, warnings are errors, and no floating-point contraction: the float32 loops must do exactly
#: the multiplies and adds written in the source (as the C28x FPU does), not fused ones.
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra", "-Wconversion",
          "-Wsign-conversion", "-Werror", "-pedantic")
LIBS = ("-lm",)
#: forced in front of every source by the C28x-model build
C28X_MODEL_HEADER = Path("host") / "c28x_model.h"


class FirmwareBuildError(HilError):
    """The C compiler is missing or the firmware does not compile."""


def sources(root: Path = FIRMWARE_DIR) -> list[Path]:
    """Every C source that goes into the host build, in a fixed order."""
    return sorted(p for d in SOURCE_DIRS for p in (root / d).glob("*.c"))


def _headers(root: Path) -> list[Path]:
    return sorted(p for d in INCLUDE_DIRS for p in (root / d).glob("*.h"))


def _compiler() -> str:
    cc = os.environ.get("CC", "cc")
    path = shutil.which(cc)
    if path is None:
        raise FirmwareBuildError(f"CC: expected a C compiler on PATH (gcc or clang), but got {cc!r} (not found)")
    return path


def model_flags(root: Path = FIRMWARE_DIR, c28x_model: bool = False) -> list[str]:
    """The flags that select the data model: none for this machine's, the forced shim for the C28x's."""
    return ["-include", str(root / C28X_MODEL_HEADER)] if c28x_model else []


def build_key(root: Path = FIRMWARE_DIR, cc: str | None = None, c28x_model: bool = False) -> str:
    """Hash of the compiler, the flags (the data model's included) and every source and header
    (names and contents)."""
    cc = cc or _compiler()
    h = hashlib.sha256()
    version = subprocess.run([cc, "--version"], capture_output=True, text=True, check=False).stdout
    h.update(version.encode())
    h.update(" ".join(CFLAGS + LIBS).encode())
    if c28x_model:  # the path is the tree's; the hash names the model, and the shim's text is hashed below
        h.update(b"\0c28x-model:" + str(C28X_MODEL_HEADER).encode())
    for p in sources(root) + _headers(root):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def default_build_dir(root: Path = FIRMWARE_DIR) -> Path:
    """``build/`` beside the sources in a checkout; for an installed package, a per-user cache
    (``$XDG_CACHE_HOME/hil/firmware``, else ``~/.cache/hil/firmware``), never site-packages."""
    if resources.checkout() is not None:
        return root / "build"
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "hil" / "firmware"


def build(root: Path = FIRMWARE_DIR, build_dir: Path | None = None, c28x_model: bool = False) -> Path:
    """Compile the firmware into a shared library (or reuse the one for the same sources); its path.
    ``c28x_model``: with the 8-bit types 16 bits wide, as on the C28x (see the module's doc)."""
    cc = _compiler()
    build_dir = Path(build_dir) if build_dir is not None else default_build_dir(root)
    if c28x_model and not (root / C28X_MODEL_HEADER).is_file():
        raise FirmwareBuildError(f"c28x_model: expected the data-model shim at {root / C28X_MODEL_HEADER}, but got no such file")
    tag = "c28x-" if c28x_model else ""
    lib = build_dir / f"libhil_firmware-{tag}{build_key(root, cc, c28x_model)}.so"
    if lib.is_file():
        return lib
    build_dir.mkdir(parents=True, exist_ok=True)
    srcs = sources(root)
    if not srcs:
        raise FirmwareBuildError(f"firmware sources: expected C files under {root}, but got none")
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=build_dir)
    os.close(fd)
    cmd = [cc, *CFLAGS, *model_flags(root, c28x_model), *(f"-I{root / d}" for d in INCLUDE_DIRS), "-o", tmp, *map(str, srcs), *LIBS]
    log.info("building firmware: %s", " ".join(cmd))
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        os.unlink(tmp)
        raise FirmwareBuildError(f"firmware build: expected {Path(cc).name} to compile {root}, but it failed:\n{done.stderr.strip()}")
    os.replace(tmp, lib)  # atomic: a concurrent build of the same key just replaces an identical file
    return lib


@functools.cache
def load(root: Path = FIRMWARE_DIR, c28x_model: bool = False) -> ctypes.CDLL:
    """The firmware built for this machine (or in the C28x data model), loaded (built on first use).
    The two builds are separate libraries with separate HAL state, and may be loaded side by side."""
    return ctypes.CDLL(str(build(root, c28x_model=c28x_model)))


# --- generated pack/unpack code -------------------------------------------------------------------

GENERATED_DIR = FIRMWARE_DIR / "generated"
#: the board's node in the DBC: cantools generates the messages it sends or receives, i.e. exactly
#: the board-facing ones (CONTROL, ENVELOPE, HEARTBEAT_BOARD, STATUS_BOARD)
BOARD_NODE = "BOARD"
#: raw integers only: the board works in ADC codes and never needs the physical (double) values
GENERATE_OPTIONS = ("--node", BOARD_NODE, "--no-floating-point-numbers")
GENERATED_FILES = ("hil.h", "hil.c")
_STAMP = " * @brief This header file was generated by cantools version "
_STAMP_C = " * @brief This source file was generated by cantools version "


def _normalise(text: str) -> str:
    """Drop the generation date from cantools' banner so the checked-in files are reproducible."""
    out = []
    for line in text.splitlines(keepends=True):
        for stamp in (_STAMP, _STAMP_C):
            if line.startswith(stamp):
                version = line[len(stamp):].split()[0] if line[len(stamp):].split() else "?"
                line = f"{stamp}{version} from protocols/hil.dbc (`hil firmware generate`).\n"
        out.append(line)
    return "".join(out)


def generate_text(dbc: Path = DBC_PATH) -> dict[str, str]:
    """The generated pack/unpack C for ``dbc`` ({file name: text}), by the cantools command line."""
    import sys

    if not Path(dbc).is_file():
        raise FirmwareBuildError(f"dbc: expected the wire contract at {dbc}, but got no such file")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "cantools", "generate_c_source", *GENERATE_OPTIONS, "--database-name", "hil", "-o", tmp, str(dbc)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise FirmwareBuildError(f"cantools generate_c_source: expected C source for {dbc}, but it failed:\n{done.stderr.strip()}")
        return {name: _normalise((Path(tmp) / name).read_text()) for name in GENERATED_FILES}


def generate(dbc: Path = DBC_PATH, out_dir: Path = GENERATED_DIR) -> list[Path]:
    """(Re)write firmware_stub/generated/ from the DBC; the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in generate_text(dbc).items():
        (out_dir / name).write_text(text)
        written.append(out_dir / name)
    return written


def stale_files(dbc: Path = DBC_PATH, out_dir: Path = GENERATED_DIR) -> list[str]:
    """Names of generated files that differ from what the DBC generates now (empty: up to date)."""
    fresh = generate_text(dbc)
    return [name for name, text in fresh.items() if not (out_dir / name).is_file() or (out_dir / name).read_text() != text]
