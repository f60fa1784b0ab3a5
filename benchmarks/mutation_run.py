"""Mutation run: many damaged scenarios and recordings through the commands a user runs on them,
counting tracebacks and hangs (issue 12: at least 500 of each, zero of both).

    .venv/bin/python benchmarks/mutation_run.py [--scenarios 500] [--recordings 500] [--seed 1]
                                               [--jobs 2] [--timeout 30] [--out DIR] [--json]

Scenarios: a shipped scenario with one to three changes of its structure (a value replaced by
NaN, inf, 1e308, -1, a huge integer, an empty or odd string, a list or a table; a type changed; a
key deleted, misspelt, added or odd; values swapped; a section copied) and/or of its bytes (bit
flips, truncations, zeroed, deleted or duplicated ranges, inserted TOML punctuation, a line
repeated), run as `hil offline FILE --json` (nine in ten) or `hil import LOG -o OUT --scenario
FILE`. A scenario that loads and would simulate more than --max-samples samples gets
--set scenario.duration_s=... (and metrics.start_s=0 when its window starts later) so each case
stays short; the table counts those as "capped".

Recordings: a small valid recording (default: the fuzz corpus's, 4 ms of a bench run with its
scenario attached) damaged at the byte level (bit flips, truncation, zeroed ranges) or in its
content written again with valid CRCs (tests/fuzz_mutate_recording.py: a payload byte, a
counter, an id, a length, a receive time, frames dropped/repeated/reordered, a metadata value,
the attached scenario), run as `hil info`, `hil report` (numbers only, one in ten with figures,
some with --truth scenario or none) and `hil export -o FILE.log/.asc/.blf/.csv/.trc/.mf4`.

Each case runs the real command line in-process (hil.cli.main.main, as `hil` runs it) in one of
--jobs worker processes, with its own directory, an alarm after --timeout seconds and an
address-space cap (4 GB, so an unbounded allocation is a MemoryError, not the machine's memory);
a worker that does not answer within --timeout + 30 s is killed with its process group and the
case counted as a hang. A traceback is an exception escaping main() or "Traceback" on stderr.
Exit 1 when any case gave a traceback or hung; the inputs of those cases are kept in --out.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import select
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
sys.path.insert(0, str(TESTS))
sys.path.insert(0, str(ROOT))

CORPUS = TESTS / "fuzz_corpus"
DEFAULT_RECORDING = CORPUS / "mcap" / "seed-scenario"
LOG_SEED = CORPUS / "logs" / "seed-log"  # a suffix byte, then a candump log
WORKER_MEMORY_BYTES = 4 << 30
EXPORT_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc", ".mf4")


# --- the cases -----------------------------------------------------------------------------------

def scenario_case(i: int, seed: int, case_dir: Path, log_path: Path) -> dict:
    import tomllib

    import fuzz_toml

    from hil import scenario

    rng = random.Random(f"{seed}-scenario-{i}")
    name = scenario.shipped()[i % len(scenario.shipped())]
    text = scenario.resolve_path(name).read_bytes()
    how = rng.choices(["structure", "bytes", "both"], weights=[6, 3, 1])[0]
    done = []
    if how in ("structure", "both"):
        data = tomllib.loads(text.decode())
        for _ in range(rng.choice([1, 1, 2, 3])):
            data, what = fuzz_toml.mutate(data, rng)
            done.append(what)
        text = fuzz_toml.dumps(data).encode()
    if how in ("bytes", "both"):
        for _ in range(rng.choice([1, 1, 2])):
            text, what = fuzz_toml.mutate_text(text, rng)
            done.append(what)
    path = case_dir / "scenario.toml"
    path.write_bytes(text)
    if rng.random() < 0.9:
        command, argv = "offline", ["offline", str(path), "--json"]
    else:
        command, argv = "import", ["import", str(log_path), "-o", str(case_dir / "out.mcap"), "--scenario", str(path)]
    return {"kind": "scenario", "command": command, "argv": argv, "mutation": f"{name}: {how}: " + "; ".join(done), "input": str(path),
            "cap_scenario": str(path) if command == "offline" else None}


def recording_case(i: int, seed: int, case_dir: Path, base: bytes, scratch: Path) -> dict:
    import fuzz_mutate_recording

    rng = random.Random(f"{seed}-recording-{i}")
    how = rng.choices(["flip", "truncate", "zero", "content"], weights=[3, 2, 2, 3])[0]
    data = base
    if how == "flip":
        b = bytearray(base)
        for _ in range(rng.choice([1, 1, 2, 4, 8])):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        data, what = bytes(b), "bit flips"
    elif how == "truncate":
        k = rng.randrange(len(base))
        data, what = base[:k], f"truncated at {k} of {len(base)}"
    elif how == "zero":
        k, n = rng.randrange(len(base)), rng.choice([1, 8, 64, 512, 4096])
        data, what = base[:k] + bytes(len(base[k:k + n])) + base[k + n:], f"zeroed {n} bytes at {k}"
    else:
        out = fuzz_mutate_recording.mutate_content(base, rng, scratch)
        data, what = out if out else (base, "content (unreadable base)")
    path = case_dir / "recording.mcap"
    path.write_bytes(data)
    command = ("info", "report", "report", "export")[i % 4]
    if command == "info":
        argv = ["info", str(path), "--json"]
    elif command == "report":
        argv = ["report", str(path), "--json", "--out", str(case_dir / "report")]
        if rng.random() < 0.9:
            argv.append("--no-figures")
        argv += rng.choice([[], [], ["--truth", "scenario"], ["--truth", "none"], ["--commanded-speed", "100"]])
    else:
        argv = ["export", str(path), "-o", str(case_dir / f"out{rng.choice(EXPORT_SUFFIXES)}")]
    return {"kind": "recording", "command": command, "argv": argv, "mutation": f"{how}: {what}", "input": str(path), "cap_scenario": None}


# --- the worker: one case at a time, in-process --------------------------------------------------

class Hang(BaseException):  # noqa: N818 - raised by the alarm, not an error of the code under test
    pass


def _capped(argv: list[str], scenario_path: str | None, max_samples: int) -> tuple[list[str], bool]:
    """``argv`` with overrides that keep an offline run under ``max_samples`` samples."""
    if scenario_path is None:
        return argv, False
    from hil.errors import UsageError
    from hil.scenario import loader

    try:
        s = loader.load(scenario_path)
    except UsageError:
        return argv, False  # the command says so itself
    if s.n_samples <= max_samples:
        return argv, False
    duration_s = max_samples / s.sample_rate_hz
    extra = ["--set", f"scenario.duration_s={duration_s!r}"]
    if s.window.start_s >= duration_s:
        extra += ["--set", "metrics.start_s=0"]
    return argv + extra, True


def run_case(case: dict) -> dict:
    from hil.cli import main as cli

    argv, capped = _capped(case["argv"], case.get("cap_scenario"), case["max_samples"])
    out, err = io.StringIO(), io.StringIO()
    exit_code, escaped = None, None

    def alarm(*_):
        raise Hang()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(int(case["timeout_s"]))
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            exit_code = cli.main(argv)
    except Hang:
        exit_code = "hang"
    except SystemExit as e:
        exit_code = e.code if isinstance(e.code, int) else 1
    except BaseException as e:  # noqa: BLE001 - what escapes main() is the finding
        escaped = "".join(traceback.format_exception(e))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    elapsed = time.perf_counter() - t0
    stderr = err.getvalue() + (escaped or "")
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    return {"id": case["id"], "argv": argv, "capped": capped, "exit": exit_code if escaped is None else "traceback",
            "traceback": escaped is not None or "Traceback" in stderr, "hang": exit_code == "hang", "elapsed_s": elapsed,
            # bad input is one line: exit 2 and exactly one "error:" line, nothing else but warnings
            "multi_line_error": exit_code == 2 and (len(errors) != 1 or any(not ln.startswith(("error: ", "WARNING ")) for ln in lines)),
            "stderr_tail": stderr[-1500:]}


def worker() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_BYTES, resource.getrlimit(resource.RLIMIT_AS)[1]))
    import hil.cli.main  # noqa: F401 - imports (and numba's cache) before the first case's clock starts

    # the worker's own stdout carries the answers; the commands print into the case's buffers
    channel = os.fdopen(os.dup(1), "w", buffering=1)
    for line in sys.stdin:
        case = json.loads(line)
        here = os.getcwd()
        os.chdir(case["dir"])
        try:
            r = run_case(case)
        finally:
            os.chdir(here)
        channel.write(json.dumps(r, default=str) + "\n")


# --- the parent: cases to workers, a hang watchdog, the table ------------------------------------

class Worker:
    def __init__(self):
        self.p = None

    def start(self):
        self.p = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True, cwd=ROOT)

    def run(self, case: dict, deadline_s: float) -> dict:
        if self.p is None or self.p.poll() is not None:
            self.start()
        self.p.stdin.write(json.dumps(case) + "\n")
        self.p.stdin.flush()
        ready, _, _ = select.select([self.p.stdout], [], [], deadline_s)
        line = self.p.stdout.readline() if ready else ""
        if line:
            return json.loads(line)
        # no answer: stuck where the alarm cannot reach (inside C code), or the process died
        died = self.p.poll() is not None
        self.stop()
        return {"id": case["id"], "argv": case["argv"], "capped": False, "exit": "died" if died else "hang", "traceback": died,
                "hang": not died, "elapsed_s": deadline_s, "multi_line_error": False,
                "stderr_tail": "the worker died (killed by the system?)" if died else f"no answer in {deadline_s:g} s: killed"}

    def stop(self):
        if self.p is not None and self.p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait()
        self.p = None


def run_all(cases: list[dict], jobs: int, timeout_s: float) -> list[dict]:
    results: list[dict] = []
    lock = threading.Lock()
    queue = list(reversed(cases))

    def loop():
        w = Worker()
        try:
            while True:
                with lock:
                    if not queue:
                        return
                    case = queue.pop()
                r = w.run(case, timeout_s + 30)
                with lock:
                    results.append(r)
        finally:
            w.stop()

    threads = [threading.Thread(target=loop) for _ in range(max(1, jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sorted(results, key=lambda r: r["id"])


def summarise(cases: list[dict], results: list[dict]) -> dict:
    by_id = {c["id"]: c for c in cases}
    rows = {}
    for r in results:
        c = by_id[r["id"]]
        row = rows.setdefault((c["kind"], c["command"]), {"kind": c["kind"], "command": c["command"], "cases": 0, "exit_0": 0, "exit_1": 0,
                                                          "exit_2": 0, "exit_other": 0, "tracebacks": 0, "hangs": 0,
                                                          "multi_line_errors": 0, "capped": 0, "times_s": []})
        row["cases"] += 1
        key = {0: "exit_0", 1: "exit_1", 2: "exit_2"}.get(r["exit"], "exit_other")
        row[key] += 1
        row["tracebacks"] += bool(r["traceback"])
        row["hangs"] += bool(r["hang"])
        row["multi_line_errors"] += bool(r["multi_line_error"])
        row["capped"] += bool(r["capped"])
        row["times_s"].append(r["elapsed_s"])
    for row in rows.values():
        t = row.pop("times_s")
        row["median_s"], row["max_s"] = statistics.median(t), max(t)
    failures = [{**by_id[r["id"]], **{k: r[k] for k in ("exit", "traceback", "hang", "stderr_tail", "argv")}}
                for r in results if r["traceback"] or r["hang"]]
    odd = [{"id": r["id"], "argv": r["argv"], "mutation": by_id[r["id"]]["mutation"], "stderr_tail": r["stderr_tail"]}
           for r in results if r["multi_line_error"]]
    totals = {k: sum(row[k] for row in rows.values()) for k in ("cases", "exit_0", "exit_1", "exit_2", "exit_other", "tracebacks", "hangs",
                                                                "multi_line_errors", "capped")}
    return {"rows": list(rows.values()), "totals": totals, "failures": failures, "multi_line_errors": odd}


def table(s: dict) -> str:
    head = f"{'kind':10}{'command':9}{'cases':>7}{'exit 0':>8}{'exit 1':>8}{'exit 2':>8}{'other':>7}{'tracebk':>9}{'hangs':>7}" \
           f"{'multi-ln':>9}{'capped':>8}{'median s':>10}{'max s':>8}"
    out = [head]
    for r in s["rows"]:
        out.append(f"{r['kind']:10}{r['command']:9}{r['cases']:>7}{r['exit_0']:>8}{r['exit_1']:>8}{r['exit_2']:>8}{r['exit_other']:>7}"
                   f"{r['tracebacks']:>9}{r['hangs']:>7}{r['multi_line_errors']:>9}{r['capped']:>8}{r['median_s']:>10.3f}{r['max_s']:>8.2f}")
    t = s["totals"]
    out.append(f"{'total':19}{t['cases']:>7}{t['exit_0']:>8}{t['exit_1']:>8}{t['exit_2']:>8}{t['exit_other']:>7}{t['tracebacks']:>9}"
               f"{t['hangs']:>7}{t['multi_line_errors']:>9}{t['capped']:>8}")
    for f in s["failures"][:20]:
        last = [ln for ln in f["stderr_tail"].strip().splitlines() if ln.strip()][-1:] or ["?"]
        out.append(f"  {'HANG' if f['hang'] else 'TRACEBACK'} case {f['id']} ({f['mutation'][:80]}): {' '.join(f['argv'][:2])} ... -> {last[0][:160]}")
    for f in s["multi_line_errors"][:10]:
        out.append(f"  multi-line error, case {f['id']} ({f['mutation'][:80]}): {f['stderr_tail'].strip()[:200]!r}")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=500, help="scenario mutations (default 500)")
    ap.add_argument("--recordings", type=int, default=500, help="recording mutations (default 500)")
    ap.add_argument("--seed", type=int, default=1, help="the run's seed: the same seed gives the same cases")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds a case may take before it is a hang (default 30)")
    ap.add_argument("--max-samples", type=int, default=20_000, help="longest offline run a scenario case simulates (default 20000)")
    ap.add_argument("--recording", type=Path, default=DEFAULT_RECORDING, help="the valid recording to damage")
    ap.add_argument("--out", type=Path, help="keep every case here (default: a temporary directory, kept only for failures)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker()
        return 0
    for flag, v in (("--scenarios", args.scenarios), ("--recordings", args.recordings), ("--jobs", args.jobs), ("--max-samples", args.max_samples)):
        if v < 0 or (flag in ("--jobs", "--max-samples") and v < 1):
            ap.error(f"{flag}: expected a count >= {1 if flag in ('--jobs', '--max-samples') else 0}, but got {v}")
    if not args.timeout > 0:
        ap.error(f"--timeout: expected a number of seconds > 0, but got {args.timeout}")
    work = args.out or Path(tempfile.mkdtemp(prefix="hil-mutation-"))
    work.mkdir(parents=True, exist_ok=True)
    log_path = work / "seed.log"
    log_path.write_bytes(LOG_SEED.read_bytes()[1:])
    base = args.recording.read_bytes()
    scratch = work / "scratch"
    scratch.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    cases = []
    for i in range(args.scenarios + args.recordings):
        d = work / f"case-{i:05d}"
        d.mkdir(exist_ok=True)
        c = (scenario_case(i, args.seed, d, log_path) if i < args.scenarios
             else recording_case(i - args.scenarios, args.seed, d, base, scratch))
        cases.append(c | {"id": i, "dir": str(d), "timeout_s": args.timeout, "max_samples": args.max_samples})
    results = run_all(cases, args.jobs, args.timeout)
    s = summarise(cases, results)
    s.update({"seed": args.seed, "jobs": args.jobs, "timeout_s": args.timeout, "wall_s": time.perf_counter() - t0,
              "recording": str(args.recording), "out": str(work)})
    failed = {f["id"] for f in s["failures"]}
    if args.out is None:  # keep only what failed
        for c in cases:
            if c["id"] not in failed:
                shutil.rmtree(c["dir"], ignore_errors=True)
        shutil.rmtree(scratch, ignore_errors=True)
        if not failed:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(s, indent=2, default=str))
    else:
        print(table(s))
        print(f"{s['totals']['cases']} cases in {s['wall_s']:.1f} s on {args.jobs} workers (seed {args.seed})"
              + (f"; failing cases kept in {work}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
