"""Write the fuzz targets' seed corpora (tests/fuzz_corpus/<target>/seed-*) with hil's own writers.

    .venv/bin/python tests/fuzz_corpus/make_seeds.py

Seeds are small valid inputs, so the fuzzers start from files that get past the magic and the
first checks; regression-* files beside them are inputs that once broke a target (kept, never
rewritten here). The recordings and logs hold a few milliseconds of a bench run, so the corpus
stays far below 1 MB.
"""

from __future__ import annotations

import random
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

from hil import scenario  # noqa: E402
from hil.bus import config, pycan  # noqa: E402
from hil.recording import mcap_io  # noqa: E402
from hil.recording.session import recorder_for  # noqa: E402


def _write(target: str, name: str, data: bytes) -> None:
    d = HERE / target
    d.mkdir(exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


def _short(seconds: float):
    return scenario.load("bench-default", [f"scenario.duration_s={seconds}", "metrics.start_s=0"])


def _frames(seconds: float):
    """What a bench run of ``seconds`` puts on the bus (ENVELOPE, TRUTH, ESTIMATE, HEARTBEAT and
    STATUS of simulator and demodulator), from the live nodes driven on made-up time: always in
    the wire format of this checkout, with no clock and no bus."""
    from hil.bus.interface import Frame
    from hil.live.demodulator import DemodulatorNode
    from hil.live.simulator import SimulatorNode

    scn = _short(seconds)
    sim, dem = SimulatorNode(scn, truth_every=10), DemodulatorNode(scn, warm_up=False)
    t_ns, step_ns, frames = 1_797_130_682_000_000_000, 500_000, []
    while not sim.finished and t_ns < 1_797_130_682_000_000_000 + 2 * int(seconds * 1e9):
        # a tick's frames received 20 us apart, as a bus delivers them; the demodulator answers 100 us on
        sent = [Frame(o.frame_id, bytes(o.data), o.fd, t_ns + 20_000 * i) for i, o in enumerate(sim.update(t_ns, []))]
        sim.after_send(t_ns, 0)
        answers = [Frame(o.frame_id, bytes(o.data), o.fd, t_ns + 100_000 + 20_000 * i) for i, o in enumerate(dem.update(t_ns + 100_000, sent))]
        dem.after_send(t_ns + 100_000, 0)
        frames += sent + answers
        t_ns += step_ns
    return frames


def scenarios() -> None:
    for name in scenario.shipped():
        text = scenario.resolve_path(name).read_text()
        # comments cost the fuzzer bytes and teach it nothing
        text = "\n".join(ln for ln in (re.sub(r"\s+#.*$", "", ln) for ln in text.splitlines()) if ln and not ln.startswith("#"))
        _write("scenario", name, text.encode() + b"\n")
    _write("scenario", "table-file", b'[trajectory]\nkind = "table"\nfile = "traj.csv"\n[demodulators.atan]\n')
    _write("scenario", "table-inline", b'[scenario]\nduration_s = 1.0\n[trajectory]\nkind = "table"\nt_s = [0, 0.5, 1]\n'
                                      b'theta_rad = [0, 1, 3]\n[demodulators.t3]\nkind = "type3"\nripple_db = 0.5\n')
    _write("scenario", "faults", b'[trajectory]\nkind = "constant_speed"\nomega_rad_s = 6.28\n[faults]\nseed = 3\n'
                                 b'[[faults.events]]\nkind = "drop"\nstart_s = 0.5\nduration_s = 0.1\nprobability = 0.5\n'
                                 b'[[faults.events]]\nkind = "corrupt"\nstart_s = 1\nduration_s = 0.2\nbits = 3\n')


def _dict_entry(token: str) -> str:
    return '"' + "".join(c if 32 <= ord(c) < 127 and c not in '"\\' else f"\\x{ord(c):02x}" for c in token) + '"'


def scenario_dict() -> None:
    """libFuzzer's dictionary for fuzz_scenario.py: the format's sections, keys and kinds, and odd
    TOML values, which byte mutations alone reach slowly."""
    import dataclasses

    from hil.core import trajectories
    from hil.core.demodulators import LoopOptions
    from hil.core.faults import Detection
    from hil.core.metrics import Window
    from hil.core.resolver import Adc, Resolver
    from hil.scenario import faults, loader

    toks = {f"\n{sec}\n" for sec in ("[scenario]", "[trajectory]", "[resolver]", "[resolver.adc]", "[metrics]", "[detection]",
                                      "[faults]", "[[faults.events]]", "[demodulators.type2]", "[demodulators.type3]",
                                      "[demodulators.atan]", "[demodulators.x]")}
    for cls in (*trajectories.TRAJECTORIES.values(), Resolver, Adc, Window, Detection, LoopOptions, *loader.DEMODULATOR_KINDS.values()):
        toks |= {f"\n{f.name} = " for f in dataclasses.fields(cls)}
    toks |= {f"\n{name} = " for spec in faults.PARAMS.values() for name in spec}
    toks |= {f"\n{k} = " for k in ("name", "description", "duration_s", "sample_rate_hz", "kind", "file", "seed", "events", "start_s")}
    toks |= {f'"{k}"' for k in (*trajectories.TRAJECTORIES, *loader.DEMODULATOR_KINDS, *faults.PARAMS)}
    toks |= {"nan", "inf", "-inf", "+inf", "1e308", "-1e308", "1e-320", "0", "-1", "-0.0", "18446744073709551616", "true", "false",
             "[]", "[1, 2]", "[[]]", "{}", "{ a = 1 }", '"\\n"', '"\\u0000"', '"a\\nb" = 1', '"""', "'''", '""',
             "1979-05-27T07:32:00Z", '"/dev/zero"', '"traj.csv"', "0x7FF", "1_000", "= ", ".", '"', "#", "\\"}
    (HERE / "scenario.dict").write_text("# libFuzzer dictionary for tests/fuzz_scenario.py (tests/fuzz_corpus/make_seeds.py writes it)\n"
                                        + "".join(_dict_entry(t) + "\n" for t in sorted(toks)))


def logs_dict() -> None:
    """libFuzzer's dictionary for fuzz_logs.py: the tokens of the text formats and the BLF magics."""
    toks = ["can0", "vcan0", " Rx ", " Tx ", "#", "##", "##1", "#R", " R\n", "CANFD", " d ", "date ", "base hex  timestamps absolute\n",
            "base dec  timestamps relative\n", "Begin Triggerblock", "End TriggerBlock", "internal events logged", "Start of measurement",
            ";$FILEVERSION=2.1\n", ";$FILEVERSION=1.1\n", ";$STARTTIME=", ";$COLUMNS=N,O,T,B,I,d,R,L,D\n",
            "timestamp,arbitration_id,extended,remote,error,dlc,data\n",
            "LOGG", "LOBJ", "\x00\x00\x00\x00", "\xff\xff\xff\xff", "(", ")", "1e308", "nan", "inf", "-1", "0x1FFFFFFF", "FFFFFFFF",
            "AAAAAAAAAAA=", ",", "\n", " "]
    (HERE / "logs.dict").write_text("# libFuzzer dictionary for tests/fuzz_logs.py (tests/fuzz_corpus/make_seeds.py writes it)\n"
                                    + "".join(_dict_entry(t) + "\n" for t in toks))


def logs(tmp: Path) -> None:
    frames = _frames(0.002)
    for i, suffix in enumerate(pycan.LOG_SUFFIXES):
        path = tmp / f"seed{suffix}"
        classic_only = suffix in getattr(pycan, "CLASSIC_ONLY_SUFFIXES", (".csv", ".trc"))  # python-can has no CAN FD there
        pycan.write_log(path, [f for f in frames if not (classic_only and f.fd)], "can0")
        _write("logs", suffix.lstrip("."), bytes([i]) + path.read_bytes())  # first byte: which suffix (fuzz_logs.py)


def recordings(tmp: Path) -> None:
    frames = _frames(0.004)
    cfg = config.BusConfig("import", "seed", source="file")
    # as `hil import --scenario` writes it (with the DBC attached: 25 kB of the file), and two
    # smaller ones from the Recorder alone, without the attachments
    with recorder_for(tmp / "scenario.mcap", cfg, _short(0.004), decoded="none") as rec:
        rec.write_batch(frames)
    for name, decoded in (("bare", "none"), ("decoded", "decimated")):
        # flushed after every batch (as a logger does every 0.5 s): a chunk each, so a cut file keeps some
        with mcap_io.Recorder(tmp / f"{name}.mcap", {"hil": {"bus": cfg.describe()}}, {}, decoded=decoded, flush_interval_s=0) as rec:
            for i in range(0, len(frames), 16):
                rec.write_batch(frames[i:i + 16])
    for name in ("scenario", "bare", "decoded"):
        _write("mcap", name, (tmp / f"{name}.mcap").read_bytes())
    data = (tmp / "bare.mcap").read_bytes()
    _write("mcap", "truncated", data[: len(data) * 2 // 3])  # a logger killed mid-file


def cli() -> None:
    # raw argv seeds (an odd first byte): tests/test_bad_input.py's command lines, with @-names for files
    lines = [
        ["offline", "paper-case1", "--set", "scenario.duration_s=1e308"],
        ["offline", "@TOML", "--set", 'trajectory.kind="table"', "--set", 'trajectory.file="@FILE"'],
        ["offline", "paper-case1", "--set", 'faults.events=[{kind=["drop"], start_s=0, duration_s=1}]'],
        ["export", "@REC", "--start", "nan", "-o", "@NEWLOG"],
        ["export", "@REC", "--duration", "-1", "-o", "@NEWLOG", "--ids", "0x721"],
        ["bench", "--demod-poll-us", "inf", "--out-dir", "@DIR"],
        ["info", "@REC", "--gap-ms", "nan"],
        ["report", "@REC", "--out", "@FILE", "--truth", "scenario"],
        ["replay", "@REC", "--rate", "nan", "-i", "virtual"],
        ["protocol", "--sample-rate", "inf", "--demodulators", "99"],
        ["tune", "paper-case1", "--grid", "ripple_db=1:2:100000000", "--subject-to", "pos_peak<=1e-3"],
        ["import", "@LOG", "-o", "@NEWMCAP", "--scenario", "@BAD"],
        ["conformance", "-i", "virtual", "--sample-rate-hz", "nan"],
        ["board", "--fault-rate-factor", "inf", "--estimate-slot", "9"],
        ["control", "run", "--seconds", "0"],
        ["firmware", "coefficients", "@TOML", "-o", "@NEW"],
        ["vcan", "up", "--mtu", "-1"],
    ]
    for i, argv in enumerate(lines):
        _write("cli", f"argv-{i:02d}", b"\x01" + "\0".join(argv).encode())
    # structured seeds (an even first byte), one a command: the second byte picks the command
    # (fuzz_cli.COMMANDS), the rest its positionals, flags and values
    sys.path.insert(0, str(HERE.parent))
    import fuzz_cli

    rng = random.Random(12)
    for i, (path, _) in enumerate(fuzz_cli.COMMANDS):
        _write("cli", f"built-{'-'.join(path)}", bytes([0, i]) + rng.randbytes(40))


def main() -> None:
    for d in ("scenario", "logs", "mcap", "cli"):
        for old in (HERE / d).glob("seed-*"):
            old.unlink()
    with tempfile.TemporaryDirectory() as tmp:
        scenarios()
        scenario_dict()
        logs(Path(tmp))
        logs_dict()
        recordings(Path(tmp))
        cli()
    total = sum(p.stat().st_size for p in HERE.rglob("*") if p.is_file())
    print(f"{sum(1 for _ in HERE.rglob('seed-*'))} seeds, corpus {total} bytes")


if __name__ == "__main__":
    main()
