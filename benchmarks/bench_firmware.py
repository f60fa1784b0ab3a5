"""Benchmark of the board firmware on the host (prints figures; not a test).

    .venv/bin/python benchmarks/bench_firmware.py [--samples N] [--json]

- float32 C loop (hil_loop_process) samples/s for type II and type III, against the float64 host loop;
- the board firmware's sampling-to-frames path (host_board_run: ADC read, optional loop, ENVELOPE
  packing by the generated C, host HAL queue) in samples/s, with and without the on-board loop;
- the stand-in board's step (resolver model + firmware + fault handling) in samples/s of
  simulated time, i.e. how far above real time (10 kHz) the stand-in runs on this machine.
"""

from __future__ import annotations

import argparse
import json
import time

from bench_core import best_of  # benchmarks/ is on sys.path when run as a script

from hil import scenario
from hil.board.ffi import BoardFirmware
from hil.board.float32 import Float32Loop, coefficients, reference_loop
from hil.board.standin import StandInBoard
from hil.core.resolver import sample
from hil.protocol import wire


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    scn = scenario.load("paper-case1", ["resolver.adc.enabled=true"])
    s = sample(scn.resolver, scn.trajectory, 0, a.samples, scn.sample_rate_hz)
    out = {"samples": a.samples}
    for name in ("type2", "type3"):
        cfg = scn.demodulators[name]
        ref = reference_loop(cfg, scn.sample_rate_hz)
        ref.process(s.y_s[:1000], s.y_c[:1000])  # compile
        out[f"{name}_float64_host_samples_per_s"] = a.samples / best_of(lambda cfg=cfg: reference_loop(cfg, scn.sample_rate_hz).process(s.y_s, s.y_c))
        out[f"{name}_float32_c_samples_per_s"] = a.samples / best_of(lambda cfg=cfg: Float32Loop(cfg, scn.sample_rate_hz).process(s.y_s, s.y_c))
    with BoardFirmware() as fw:
        def board_run(with_loop):
            fw.set_loop(coefficients(scn.demodulators["type3"], scn.sample_rate_hz) if with_loop else None)
            fw.receive(wire.frame_id("CONTROL"), wire.control_payload("RESET", "BOARD", seq=1))
            fw.receive(wire.frame_id("CONTROL"), wire.control_payload("START", "BOARD", seq=2))
            fw.poll()
            for i in range(0, a.samples, 8000):  # the host TX queue holds 8192 frames
                fw.run_samples(s.code_s[i:i + 8000], s.code_c[i:i + 8000])
                fw.sent()
        out["board_firmware_samples_per_s"] = a.samples / best_of(lambda: board_run(False))
        out["board_firmware_with_loop_samples_per_s"] = a.samples / best_of(lambda: board_run(True))
    with StandInBoard(scn) as board:
        board.receive(wire.frame_id("CONTROL"), wire.control_payload("START", "BOARD", seq=1))
        sim_s, step_ns = 2.0, 1_000_000
        t = time.perf_counter()
        for k in range(int(sim_s * 1e9 / step_ns) + 1):
            board.step(k * step_ns)
        wall = time.perf_counter() - t
        out["stand_in_samples_per_s"] = sim_s * scn.sample_rate_hz / wall
        out["stand_in_real_time_factor"] = sim_s / wall
    if a.json:
        print(json.dumps(out, indent=2))
        return
    for k, v in out.items():
        print(f"{k:44} {v:14.4g}")


if __name__ == "__main__":
    main()
