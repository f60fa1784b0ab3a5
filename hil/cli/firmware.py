"""``hil firmware generate|build|coefficients|agreement``: the board-side C in firmware_stub/.

  generate [--check]        regenerate firmware_stub/generated/ from protocols/hil.dbc (cantools
                            generate_c_source); --check only reports whether it is stale (exit 1)
  build                     compile the firmware for this machine (as the tests do), print the library
  coefficients SCENARIO     a C header with the scenario's loop coefficients in float32
  agreement SCENARIO        float32 board loops against the float64 host loops: deviations and bound
"""

from __future__ import annotations

import json
from pathlib import Path

from hil import scenario
from hil.board import firmware
from hil.cli.common import add_scenario_argument
from hil.protocol.wire import DBC_PATH


def add_subparser(sub) -> None:
    p = sub.add_parser("firmware", help="board-side C (firmware_stub/): generate, build, loop coefficients, float32 agreement")
    s = p.add_subparsers(dest="firmware_command", metavar="ACTION")
    s.required = True
    g = s.add_parser("generate", help="regenerate firmware_stub/generated/ from protocols/hil.dbc")
    g.add_argument("--check", action="store_true", help="do not write: exit 1 if the checked-in code is stale")
    g.add_argument("--json", action="store_true", help="print JSON")
    g.set_defaults(func=run_generate)
    b = s.add_parser("build", help="compile firmware_stub for this machine (shared library for ctypes)")
    b.add_argument("--c28x-model", action="store_true", help="emulate the C28x data model (8-bit types 16 bits wide, as on the part)")
    b.add_argument("--json", action="store_true", help="print JSON")
    b.set_defaults(func=run_build)
    c = s.add_parser("coefficients", help="C header with a scenario's type II/III loop coefficients (float32)")
    add_scenario_argument(c)
    c.add_argument("-o", "--output", help="write the header here (default: standard output)")
    c.set_defaults(func=run_coefficients)
    a = s.add_parser("agreement", help="float32 board loops against the float64 host loops over a scenario")
    add_scenario_argument(a)
    a.add_argument("--json", action="store_true", help="print JSON")
    a.set_defaults(func=run_agreement)


def run_generate(args) -> int:
    if args.check:
        stale = firmware.stale_files()
        if args.json:
            print(json.dumps({"stale": stale, "up_to_date": not stale}))
        else:
            print(f"stale against {DBC_PATH.name}: {', '.join(stale)} (run `hil firmware generate`)" if stale
                  else f"{firmware.GENERATED_DIR} is up to date with {DBC_PATH}")
        return 1 if stale else 0
    written = firmware.generate()
    if args.json:
        print(json.dumps({"written": [str(p) for p in written]}))
    else:
        for p in written:
            print(f"wrote {p}")
    return 0


def run_build(args) -> int:
    lib = firmware.build(c28x_model=args.c28x_model)
    if args.json:
        print(json.dumps({"library": str(lib), "sources": [str(p) for p in firmware.sources()]}))
    else:
        print(lib)
    return 0


def run_coefficients(args) -> int:
    from hil.board.float32 import board_runs, coefficients_header

    scn = scenario.load(args.scenario, args.overrides)
    loops = {n: c for n, c in scn.demodulators.items() if board_runs(c)}
    text = coefficients_header(loops, scn.sample_rate_hz, scn.name, detection=scn.detection)
    if args.output:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


def run_agreement(args) -> int:
    from hil.board.float32 import agreement

    scn = scenario.load(args.scenario, args.overrides)
    rows = agreement(scn)
    if args.json:
        print(json.dumps({"scenario": scn.name, "sample_rate_hz": scn.sample_rate_hz, "loops": rows}, indent=2))
    else:
        print(f"{scn.name}: board float32 loops against host float64, {scn.n_samples} samples at {scn.sample_rate_hz:g} Hz")
        print(f"{'loop':10}{'max |dtheta| rad':>18}{'bound':>12}{'max |domega| rad/s':>20}{'bound':>12}  within")
        for n, r in rows.items():
            print(f"{n:10}{r['max_theta_dev_rad']:>18.3g}{r['bound_theta_rad']:>12.3g}{r['max_omega_dev_rad_s']:>20.3g}"
                  f"{r['bound_omega_rad_s']:>12.3g}  {'yes' if r['within_bound'] else 'NO'}")
    return 0 if all(r["within_bound"] for r in rows.values()) else 1
