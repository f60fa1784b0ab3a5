"""Mutations of an MCAP recording, at two depths.

Bytes (``mutate_bytes``): bit flips, truncations, zeroed, deleted or duplicated ranges, what a
damaged disk or a killed logger leaves. The recording's CRCs catch most of these inside its
chunks, so they mostly test the reader's damage handling.

Content (``mutate_content``): the recording read back (frames, metadata, attachments), one part
of it changed (a payload byte, so a counter or a value; an id, a length, a receive time; frames
dropped, repeated or reordered; a metadata value; the attached scenario through fuzz_toml) and
written again by hil's own Recorder, CRCs and all. These reach what the reader's checks let
through: the decoder, report, replay and export.

Used by tests/fuzz_mcap.py (libFuzzer's custom mutator) and benchmarks/mutation_run.py.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import fuzz_toml
import numpy as np

from hil.errors import UsageError
from hil.protocol import wire
from hil.recording import framebatch, mcap_io

ODD_TEXT = ["", "nan", "inf", "-1", "0", "1e308", "x", "[", "{", "null", "[]", "{}", '"x"', "a\nb", "10000.0", "0x10", "\u00e9"]


def mutate_bytes(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    b = bytearray(data)
    if not b:
        return b"\x89MCAP0\r\n", "magic only"
    i = rng.randrange(len(b))
    n = rng.choice([1, 4, 16, 256, 4096])
    op = rng.choice(["flip", "flip", "flips", "truncate", "zero", "delete", "duplicate"])
    if op == "flip":
        b[i] ^= 1 << rng.randrange(8)
    elif op == "flips":
        for _ in range(rng.randint(2, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif op == "truncate":
        del b[i:]
    elif op == "zero":
        b[i:i + n] = bytes(len(b[i:i + n]))
    elif op == "delete":
        del b[i:i + n]
    else:
        b[i:i] = b[i:i + n]
    return bytes(b), f"{op} at {i}" + (f" ({n} bytes)" if op in ("zero", "delete", "duplicate") else "")


class Content:
    """A recording's frames (columns), metadata and attachments, to change and write again."""

    def __init__(self, t_ns, ids, flags, length, data, metadata: dict, attachments: dict):
        self.t_ns, self.ids, self.flags, self.length, self.data = t_ns, ids, flags, length, data
        self.metadata, self.attachments = metadata, attachments

    @classmethod
    def read(cls, path: Path) -> Content | None:
        try:
            f = mcap_io.read_recording(path)
        except UsageError:
            return None
        fr = f.frames
        data = np.zeros((len(fr), 64), np.uint8)
        data[:, :fr.data.shape[1]] = fr.data[:, :64]
        return cls(fr.t_ns.astype(np.int64), fr.id.astype(np.uint32), fr.flags.copy(), fr.length.copy(), data,
                   {k: dict(v) for k, v in f.metadata.items()}, dict(f.attachments))

    def write(self, path: Path, rng: random.Random) -> None:
        path.unlink(missing_ok=True)
        att = {k: ("application/toml" if k.endswith(".toml") else "text/plain", v) for k, v in self.attachments.items()}
        with mcap_io.Recorder(path, self.metadata, att, decoded="none") as rec:
            n, k = self.t_ns.size, 0
            while k < n:  # records of varying size, as a live logger's batches are
                m = rng.randint(1, max(1, n // 3))
                sl = slice(k, k + m)
                # an MCAP log time is unsigned: a mutated negative frame time stays inside the batch only
                rec.write_record(framebatch.pack_arrays(self.t_ns[sl], self.ids[sl], self.flags[sl], self.length[sl], self.data[sl]),
                                 max(int(self.t_ns[k]), 0), int(self.t_ns[sl].size))
                k += m


IDS = sorted(m.frame_id for m in wire.database().messages)
FRAME_OPS = ("payload", "payload", "counter", "id", "length", "time", "drop", "repeat", "reorder", "flags")


def _frames(c: Content, rng: random.Random) -> str:
    n = c.t_ns.size
    if n == 0:
        return "no frames"
    k = rng.randrange(n)
    op = rng.choice(FRAME_OPS)
    if op == "payload":
        c.data[k, rng.randrange(64)] ^= 1 << rng.randrange(8)
    elif op == "counter":  # the first bytes carry the counters of ENVELOPE, TRUTH and ESTIMATE
        c.data[k, rng.randrange(4)] = rng.randrange(256)
    elif op == "id":
        c.ids[k] = rng.choice([*IDS, 0, 0x7FF, 0x1FFFFFFF, rng.randrange(0x800)])
    elif op == "length":
        c.length[k] = rng.choice([0, 1, 7, 8, 9, 12, 64, rng.randrange(65)])
    elif op == "time":
        c.t_ns[k] = rng.choice([0, -1, 2**63 - 1, -(2**63), int(c.t_ns[k]) + rng.choice([1, -1, 10**9, -(10**9), 10**15])])
    elif op == "flags":
        c.flags[k] = rng.randrange(16)
    else:
        a, b = sorted(rng.randrange(n + 1) for _ in range(2))
        idx = np.arange(n)
        if op == "drop":
            idx = np.concatenate([idx[:a], idx[b:]])
        elif op == "repeat":
            idx = np.concatenate([idx[:b], idx[a:b], idx[b:]])
        else:
            idx = idx.copy()
            rng.shuffle(idx[a:b])
        c.t_ns, c.ids, c.flags, c.length, c.data = c.t_ns[idx], c.ids[idx], c.flags[idx], c.length[idx], c.data[idx]
        return f"{op} frames {a}:{b}"
    return f"{op} of frame {k}"


def _metadata(c: Content, rng: random.Random) -> str:
    slots = [(name, key) for name, d in c.metadata.items() for key in d]
    if not slots:
        c.metadata["scenario"] = {"sample_rate_hz": rng.choice(ODD_TEXT)}
        return "metadata scenario added"
    name, key = rng.choice(slots)
    value = c.metadata[name][key]
    if key in ("data_json", "overrides") and rng.random() < 0.7:
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = None
        if isinstance(parsed, dict):
            parsed, what = fuzz_toml.mutate(parsed, rng)
            c.metadata[name][key] = json.dumps(parsed)
            return f"metadata {name}.{key}: {what}"
        if isinstance(parsed, list):
            c.metadata[name][key] = json.dumps([*parsed, rng.choice(["scenario.duration_s=1e308", "x", "a=b=c", 1, None])])
            return f"metadata {name}.{key}: override added"
    if rng.random() < 0.2:
        del c.metadata[name][key]
        return f"metadata {name}.{key} deleted"
    c.metadata[name][key] = rng.choice([*ODD_TEXT, value[: len(value) // 2], value + value])
    return f"metadata {name}.{key} = {c.metadata[name][key]!r:.40}"


def _attachment(c: Content, rng: random.Random) -> str:
    if not c.attachments:
        c.attachments["x.toml"] = b"[scenario]\nname = 1\n"
        return "attachment added"
    name = rng.choice(sorted(c.attachments))
    if name.endswith(".toml"):
        c.attachments[name] = fuzz_toml.mutate_scenario_bytes(c.attachments[name], rng)
    else:
        c.attachments[name] = fuzz_toml.mutate_text(c.attachments[name], rng)[0]
    return f"attachment {name}"


def mutate_content(data: bytes, rng: random.Random, scratch: Path) -> tuple[bytes, str] | None:
    """The recording in ``data`` with one to three parts of its content changed, written again;
    None when ``data`` is no recording the reader can read."""
    src = scratch / "content-in.mcap"
    src.write_bytes(data)
    c = Content.read(src)
    if c is None:
        return None
    done = []
    for _ in range(rng.choice([1, 1, 2, 3])):
        part = rng.choices([_frames, _metadata, _attachment], weights=[6, 3, 1])[0]
        done.append(part(c, rng))
    out = scratch / "content-out.mcap"
    c.write(out, rng)
    return out.read_bytes(), "; ".join(done)
