"""Progress bars for the commands that can take more than a couple of seconds (tqdm, imported only
here). A bar goes to stderr, shows only once the work has lasted ``DELAY_S``, and is off when
stderr is not a terminal or the command prints ``--json``: pipes and CI logs stay clean. The
analysis code sees only a callable ``progress(done, total)``."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from tqdm import tqdm

DELAY_S = 2.0  # work shorter than this never draws a bar

Progress = Callable[[int, int], None]


@contextmanager
def progress_bar(desc: str, json_output: bool = False, unit: str = "step", stream=None) -> Iterator[Progress | None]:
    """A ``progress(done, total)`` that draws a bar on ``stream`` (stderr), or None when it is off."""
    stream = sys.stderr if stream is None else stream
    if json_output or not stream.isatty():
        yield None
        return
    bar: tqdm | None = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit=unit, file=stream, delay=DELAY_S, leave=False, dynamic_ncols=True)
        bar.total = total
        bar.update(done - bar.n)
        if done >= total:  # the last step is drawn whatever tqdm's redraw interval says
            bar.refresh()

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()


def megabytes(progress: Progress | None) -> Progress | None:
    """A ``progress(done, total)`` in bytes shown in MB (None stays None). The end is shown whole
    (total of total) however small the file: below a megabyte it would stay 0 of 1."""
    if progress is None:
        return None

    def update(done: int, total: int) -> None:
        mb = max(total >> 20, 1)
        progress(mb if done >= total else min(done >> 20, mb), mb)

    return update
