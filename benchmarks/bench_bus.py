"""Benchmark of the udp_multicast receive decode, without the kernel (prints figures; not a test).

    .venv/bin/python benchmarks/bench_bus.py [--datagrams N] [--json]

python-can's own datagrams (its packer, standard ids, 8-byte payloads, five ids in turn) handed to
each decoder from a list, as a non-blocking socket would hand them: python-can's ``unpack_message``
(what its bus does for each), and hil's bulk reader (``hil.bus.pycan``) taking every id and
taking one id in five. Microseconds a datagram, best of five; the list's own cost is in each.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import time

import can
from can.interfaces.udp_multicast import utils

from hil.bus import pycan

IDS = (0x100, 0x200, 0x201, 0x202, 0x300)


class _Queued:
    """What ``recvmsg`` of a non-blocking socket gives, from a list (then BlockingIOError)."""

    def __init__(self, grams):
        self.grams = grams[::-1]

    def recvmsg(self, *_):
        if not self.grams:
            raise BlockingIOError
        return self.grams.pop()


def best_us(fn, n: int, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best / n * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=200_000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    n = a.datagrams
    anc = [(socket.SOL_SOCKET, 35, struct.pack("@ll", 1_765_000_000, 5))]  # an SO_TIMESTAMPNS message
    grams = [(utils.pack_message(can.Message(arbitration_id=IDS[k % len(IDS)], is_extended_id=False, data=bytes([k & 255]) * 8)),
              anc, 0, None) for k in range(n)]

    def python_can():
        for data, *_ in grams:
            utils.unpack_message(data, replace={"timestamp": 1.0}, check=True)

    def bulk(accept):
        def run():
            read = pycan._udp_reader(_Queued(grams), socket.CMSG_SPACE(16), False)
            while read(512, accept):
                pass
        return run

    out = {"datagrams": n,
           "python_can_unpack_us": best_us(python_can, n),
           "bulk_all_us": best_us(bulk(None), n),
           "bulk_one_id_in_five_us": best_us(bulk(frozenset({IDS[0]})), n)}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{n} datagrams, us a datagram (best of 5): python-can unpack_message {out['python_can_unpack_us']:.2f}, "
              f"hil bulk reader {out['bulk_all_us']:.2f} (every id), {out['bulk_one_id_in_five_us']:.2f} (one id in five)")


if __name__ == "__main__":
    main()
