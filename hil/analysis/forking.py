"""Work split over forked child processes that share the parent's memory copy-on-write: the
demodulator groups of a long replay, the figures of a report (matplotlib draws holding the GIL,
so threads would take turns at them)."""

from __future__ import annotations

import os

#: processes a split may use
WORKERS = max(1, os.cpu_count() or 1)


def forked(fn, jobs: list, meanwhile=None) -> list | None:
    """``fn(*job)`` for each job, all but the first in forked child processes (they share the
    parent's data, copy-on-write) and the first here, at the same time; the results in order
    (each child's pickled back through a pipe). None where fork is not available (the caller
    runs them one by one). ``meanwhile()``, if given, runs here after the first job, while the
    children may still be at theirs. A child's exception is raised here as it was raised there (an
    OSError with its errno and path, say); one that does not pickle, as a RuntimeError with its
    type and message. Children still running when this returns or raises are killed."""
    import multiprocessing
    import pickle

    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:
        return None
    children = []
    try:
        for job in jobs[1:]:
            r, w = ctx.Pipe(duplex=False)

            def child(w=w, job=job):
                try:
                    w.send_bytes(pickle.dumps(("ok", fn(*job))))
                except BaseException as e:  # noqa: BLE001 - whatever it was goes back to the parent
                    try:  # itself, so that the parent's callers see what they would have in one process
                        w.send_bytes(pickle.dumps(("raise", e)))
                    except Exception:  # noqa: BLE001 - an exception that does not pickle: its type and message
                        w.send_bytes(pickle.dumps(("error", f"{type(e).__name__}: {e}")))
                finally:
                    w.close()

            p = ctx.Process(target=child, daemon=True)
            p.start()
            w.close()
            children.append((p, r))
    except OSError:
        for p, _r in children:
            p.kill()
            p.join()
        return None
    try:
        first = fn(*jobs[0])
        if meanwhile is not None:
            meanwhile()
        out = [first]
        for p, r in children:
            try:
                status, value = pickle.loads(r.recv_bytes())
            except EOFError:
                status, value = "error", f"the worker process {p.pid} ended without a result (exit code {p.exitcode})"
            p.join()
            if status == "raise":
                raise value
            if status != "ok":
                raise RuntimeError(value)
            out.append(value)
        return out
    finally:
        for p, _r in children:
            if p.is_alive():
                p.kill()
                p.join()
