"""The host build of firmware_stub: cached by the hash of its sources, rebuilt when one changes,
and a compile error reported as one error naming the compiler's message."""

import shutil

import pytest

from hil.board import firmware


@pytest.fixture
def tree(tmp_path):
    root = tmp_path / "firmware_stub"
    for d in ("include", "src", "generated", "host"):
        shutil.copytree(firmware.FIRMWARE_DIR / d, root / d)
    return root


def test_build_is_cached_by_source_hash_and_rebuilt_on_change(tree):
    lib1 = firmware.build(tree)
    assert lib1.is_file() and lib1.parent == tree / "build"
    mtime = lib1.stat().st_mtime_ns
    assert firmware.build(tree) == lib1 and lib1.stat().st_mtime_ns == mtime  # reused, not rebuilt
    src = tree / "src" / "tracking_loop.c"
    src.write_text(src.read_text() + "\n/* a change */\n")
    lib2 = firmware.build(tree)
    assert lib2 != lib1 and lib2.is_file()


def test_a_header_change_also_rebuilds(tree):
    lib1 = firmware.build(tree)
    h = tree / "include" / "hal.h"
    h.write_text(h.read_text() + "\n")
    assert firmware.build(tree) != lib1


def test_compile_error_is_a_one_line_cause_with_the_compilers_message(tree):
    (tree / "src" / "broken.c").write_text("int broken(void) { return undeclared_name; }\n")
    with pytest.raises(firmware.FirmwareBuildError, match="undeclared_name"):
        firmware.build(tree)
    assert not list((tree / "build").glob("*.so"))  # no half-built library left behind


def test_missing_compiler_is_named(tree, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(firmware.FirmwareBuildError, match="no-such-cc"):
        firmware.build(tree)
