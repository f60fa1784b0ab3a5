"""``hil calibrate REC [--orders 1,2,3,4] [--truth none|frames] [-o table.toml|json] [--json]``: learn the
resolver's spatial-harmonic table from a recording at constant speed, print it and the ``--set``
overrides that apply it in a scenario's ``[correction]``. The envelope is fitted after the
recording's scenario's other correction stages (``--set correction.online=true`` switches the online
one on): what the harmonic stage will see."""

from __future__ import annotations

import json

from hil.analysis import calibrate
from hil.cli.common import SECONDS, add_set_argument, input_file, number, output_file
from hil.cli.progress import megabytes, progress_bar
from hil.recording import reader as recording


def add_subparser(sub) -> None:
    p = sub.add_parser("calibrate", help="learn the spatial-harmonic table from a constant-speed recording (no truth needed)")
    p.add_argument("recording", help="MCAP file")
    p.add_argument("--orders", default=",".join(map(str, calibrate.DEFAULT_ORDERS)), metavar="K,K,...",
                   help="orders of the mechanical angle to fit (default 1,2,3,4)")
    p.add_argument("--truth", choices=("none", "frames"), default="none",
                   help="none: fit the constant-speed angle, no truth (default); frames: fit the error against the TRUTH frames")
    p.add_argument("--pole-pairs", type=number("an integer from 1 to 64", 1, 64, integer=True),
                   help="pole pairs (default: the recording's scenario's, else 1)")
    p.add_argument("--start-s", type=SECONDS, default=0.0, help="window start in sample time (default 0)")
    p.add_argument("--end-s", type=SECONDS, help="window end in sample time (default: the end)")
    p.add_argument("--speed-tolerance", type=number("a fraction in (0, 1)", 0, 1, lo_open=True), default=calibrate.SPEED_TOLERANCE,
                   help="constant speed: each eighth of the window within this fraction of the mean speed (default 0.01)")
    p.add_argument("-o", "--output", help="write the table: NAME.toml a [correction] fragment, anything else JSON")
    add_set_argument(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    orders = calibrate.parse_orders(args.orders)
    input_file("recording", args.recording, "an MCAP recording")
    if args.output is not None:
        output_file("--output", args.output)
    with progress_bar("read", args.json, unit="MB") as p:
        rec, r = recording.load(args.recording, args.overrides, "frames" if args.truth == "frames" else "none", progress=megabytes(p),
                                estimates=False)
    scn = rec.scenario(args.overrides)
    pole_pairs = args.pole_pairs
    if pole_pairs is None:
        pole_pairs = int(getattr(scn.resolver, "pole_pairs", 1)) if scn is not None else 1
    correction = getattr(scn, "correction", None) if scn is not None else None
    cal = calibrate.calibrate(r, orders, args.truth, pole_pairs, args.start_s, args.end_s, float(args.speed_tolerance), correction)
    if args.output is not None:
        calibrate.write(cal, args.output, str(args.recording))
    if args.json:
        print(json.dumps(cal.as_dict(), indent=2))
        return 0
    print(f"{args.recording}: {cal.method}, {cal.samples} samples, {cal.start_s:g}..{cal.end_s:g} s at {cal.speed_rad_s:.6g} rad/s "
          f"(electrical); fit residual {cal.residual_rms_rad:.3g} rad RMS; ahead of the fit: {cal.precorrection}")
    for w in cal.warnings:
        print(f"warning: {w}")
    d = cal.table.to_degrees()
    print(f"{'order':>6}{'amplitude_deg':>16}{'phase_deg':>12}   (pole pairs {d['pole_pairs']})")
    for k, a, ph in zip(d["harmonic_orders"], d["harmonic_amplitudes_deg"], d["harmonic_phases_deg"]):
        print(f"{k:>6}{a:>16.5f}{ph:>12.2f}")
    print("apply with:")
    print("  " + " ".join(f"--set {o}" for o in calibrate.overrides(cal.table)))
    if args.output is not None:
        print(f"table: {args.output}")
    return 0
