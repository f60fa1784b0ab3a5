"""A bench recording decoded into a :class:`~hil.recording.model.Run`.

The frames come from the recording's ``/can/frames`` batches through
:mod:`hil.recording.mcap_io`; here they are decoded by the DBC
with numpy (:mod:`hil.protocol.columns`), sequence-checked by their counters, and matched with the scenario
the recording carries as an attachment (which gives the exact truth for every sample).

Counters: ENVELOPE and ESTIMATE carry 16-bit sample counters, TRUTH a 32-bit one. In arrival order
each counter is unwrapped against the previous one (the nearest full index), so reordering,
duplication and loss are all visible, as the live demodulator sees them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil import scenario as scenario_mod
from hil.errors import UsageError
from hil.protocol import columns, counters, wire
from hil.recording import framebatch
from hil.recording.framebatch import Frames
from hil.recording.model import Run, Stream


@dataclass
class Recording:
    """What a recording file holds, before decoding."""

    path: str
    frames: Frames
    metadata: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)  # name -> bytes
    warnings: list = field(default_factory=list)
    complete: bool = True  # False when the file was truncated (no summary)

    def scenario_text(self) -> tuple[str, str] | None:
        for name, data in self.attachments.items():
            if name.endswith(".toml"):
                return name, data.decode("utf-8", "replace")
        return None

    def slots(self) -> list[str]:
        text = self.metadata.get("scenario", {}).get("demodulator_slots", "")
        out = {}
        for item in filter(None, text.split(",")):
            k, _, name = item.partition("=")
            out[int(k)] = name
        return [out[k] for k in sorted(out)]

    def overrides(self) -> list[str]:
        import json

        text = self.metadata.get("scenario", {}).get("overrides", "")
        return json.loads(text) if text else []

    def scenario(self, overrides: list[str] | None = None):
        """The scenario the recording was made with, then ``overrides`` on top; None when it carries
        none. The effective scenario is in the metadata as JSON (file plus the run's overrides);
        older files have only the TOML attachment and the list of overrides."""
        import json
        import tomllib

        found = self.scenario_text()
        text = found[1] if found else ""
        data_json = self.metadata.get("scenario", {}).get("data_json")
        if data_json:
            data = json.loads(data_json)
        elif found is not None:
            try:
                data = scenario_mod.apply_overrides(tomllib.loads(text), self.overrides())
            except tomllib.TOMLDecodeError as e:
                raise UsageError(f"{self.path}: attachment {found[0]}: expected a scenario TOML, but got an error: {e}") from None
        else:
            return None
        return scenario_mod.from_dict(scenario_mod.apply_overrides(data, list(overrides or [])), None, text)


def sequence_stats(index: np.ndarray, step: int) -> dict:
    """Loss, duplication and reordering of frame indices in arrival order, counted as the live
    demodulator counts them (a frame behind the newest is dropped: duplicate if seen, else late)."""
    if index.size == 0:
        return {"received": 0, "lost": 0, "duplicated": 0, "out_of_order": 0, "first_index": None, "last_index": None}
    newest = np.maximum.accumulate(index)
    prev_newest = np.concatenate([[index[0] - step], newest[:-1]])
    accepted = index > prev_newest
    behind = ~accepted
    seen_before = np.zeros(index.size, bool)
    if behind.any():
        order = np.argsort(index, kind="stable")
        first_pos = np.empty(index.size, np.int64)
        srt = index[order]
        starts = np.concatenate([[True], srt[1:] != srt[:-1]])
        grp = np.cumsum(starts) - 1
        first_of_grp = order[starts]
        first_pos[order] = first_of_grp[grp]
        seen_before = first_pos < np.arange(index.size)
    duplicated = int(np.count_nonzero(behind & seen_before))
    late = int(np.count_nonzero(behind & ~seen_before))
    acc = index[accepted]
    gaps = np.diff(acc) // step - 1
    # a late frame fills a gap it had been counted in: it arrived, it is not lost
    lost = int(gaps[gaps > 0].sum()) - late
    return {"received": int(index.size), "lost": lost, "duplicated": duplicated, "out_of_order": late,
            "first_index": int(index[0]), "last_index": int(newest[-1]), "accepted": accepted}


def _messages(frames: Frames, name: str):
    fid = wire.frame_id(name)
    mask = (frames.id == fid) & ((frames.flags & framebatch.FLAG_EXTENDED) == 0)
    return mask, frames.payloads(mask, wire.message(name).length)


#: where a recording's truth comes from (``decode(truth=...)``), besides a scenario the caller gives
TRUTH_MODES = ("frames", "scenario", "none")


def load(path, overrides: list[str] | None = None, truth="frames") -> tuple[Recording, Run]:
    """Read and decode a recording file (truncated files too, with warnings)."""
    from hil.recording import mcap_io

    f = mcap_io.read_recording(path)
    rec = Recording(f.path, f.frames, f.metadata, f.attachments, list(f.warnings), f.complete)
    if len(rec.frames) == 0:
        raise UsageError(f"recording: expected CAN frames in {str(path)!r}, but it has none{' (' + f.warnings[0] + ')' if f.warnings else ''}")
    return rec, decode(rec, overrides, truth)


def decode(rec: Recording, overrides: list[str] | None = None, truth="frames") -> Run:
    """Decode a recording into a :class:`Run` (envelope, truth, estimates, statistics).

    Truth is explicit, never assumed: ``truth="frames"`` takes the recorded TRUTH frames (where
    the recording also carries its scenario and the frames agree with its trajectory, the
    trajectory gives the truth at every sample, exactly); without TRUTH frames the run has no
    truth. ``"scenario"`` takes the attached scenario's trajectory, a :class:`~hil.scenario.Scenario`
    that one's, both because the caller named them; ``"none"`` gives no truth.
    """
    frames = rec.frames
    scn = rec.scenario(overrides)
    if isinstance(truth, str) and truth not in TRUTH_MODES:
        raise UsageError(f"truth: expected one of {', '.join(TRUTH_MODES)} or a scenario, but got {truth!r}")
    if truth == "scenario" and scn is None:
        raise UsageError(f"truth: expected a scenario attached to {rec.path} to take its trajectory as truth, but it has none")
    model = scn if truth == "scenario" else (truth if not isinstance(truth, str) else None)
    warnings = list(rec.warnings)
    # envelope
    env_mask, env_payload = _messages(frames, wire.ENVELOPE)
    if not env_mask.any():
        raise UsageError(f"{rec.path}: expected ENVELOPE frames (0x{wire.frame_id(wire.ENVELOPE):03x}), but the recording has none")
    env_t = frames.t_ns[env_mask]
    raw = columns.raw_columns(wire.ENVELOPE, env_payload)
    # truth (32-bit counters) pins down the absolute sample index of the 16-bit envelope counters
    tr_mask, tr_payload = _messages(frames, wire.TRUTH)
    truth_rec = None
    if tr_mask.any():
        tr, phys = columns.raw_and_physical(wire.TRUTH, tr_payload)
        tk = tr["TruthCounter"].astype(np.int64)
        tk_full = counters.unwrap(tk, 32)
        truth_rec = (np.concatenate([tk_full, tk_full + 1]), np.concatenate([phys["TruthTheta0"], phys["TruthTheta1"]]),
                     np.concatenate([phys["TruthOmega0"], phys["TruthOmega1"]]))
    anchor = int(truth_rec[0][0]) if truth_rec is not None else None
    env_idx = counters.unwrap(raw["EnvCounter"], 16, anchor)
    stats = sequence_stats(env_idx, wire.SAMPLES_PER_ENVELOPE)
    accepted = stats.pop("accepted")
    # samples of the accepted frames, in order
    k0 = env_idx[accepted]
    idx = np.stack([k0, k0 + 1], axis=1).ravel()
    codes_s = np.stack([raw["Sin0"][accepted], raw["Sin1"][accepted]], axis=1).ravel()
    codes_c = np.stack([raw["Cos0"][accepted], raw["Cos1"][accepted]], axis=1).ravel()
    scale, offset = wire.envelope_lsb_v()
    y_s, y_c = codes_s * scale + offset, codes_c * scale + offset
    t_env = np.repeat(env_t[accepted], 2)
    meta_rate = rec.metadata.get("scenario", {}).get("sample_rate_hz")
    rate = scn.sample_rate_hz if scn is not None else (float(meta_rate) if meta_rate else None)
    if rate is None:
        rate = _rate_from_times(k0, env_t[accepted])
        warnings.append(f"no scenario in the recording: sample rate {rate:.6g} Hz estimated from arrival times")
    truth_stream, source = None, "none"
    if model is not None:  # a model the caller named: its trajectory at every sample
        th, om = model.trajectory.evaluate(idx / rate)
        truth_stream = Stream(idx, th, om)
        source = f"scenario {model.name} ({'attached' if truth == 'scenario' else 'given'}), named as truth"
    elif truth == "frames" and truth_rec is not None:
        agrees = False
        if scn is not None:  # the attached trajectory, where the TRUTH frames vouch for it, gives every sample exactly
            th_r, _ = scn.trajectory.evaluate(truth_rec[0] / scn.sample_rate_hz)
            dev = np.abs(math.pi - np.mod(math.pi - (th_r - truth_rec[1]), 2 * math.pi))
            agrees = not (dev.size and dev.max() > 2 * wire.angle_lsb_rad())
            if not agrees:
                warnings.append(f"recorded TRUTH differs from the scenario's trajectory by up to {dev.max():.3g} rad: "
                                "truth from the TRUTH frames alone")
        if agrees:
            th, om = scn.trajectory.evaluate(idx / scn.sample_rate_hz)
            truth_stream, source = Stream(idx, th, om), f"TRUTH frames (every sample from scenario {scn.name}, which they match)"
        else:
            order = np.argsort(truth_rec[0], kind="stable")
            truth_stream = Stream(truth_rec[0][order], truth_rec[1][order], truth_rec[2][order])
            source = "TRUTH frames"
    elif truth == "frames":
        warnings.append("no TRUTH frames: no truth, so no estimation errors (--truth scenario takes the attached scenario's "
                        "trajectory as truth, where that is what the rotor did)" if scn is not None else
                        "no TRUTH frames: no truth, so no estimation errors")
    # estimates, per slot
    slots = rec.slots() or (list(scn.demodulators) if scn is not None else [])
    estimates = {}
    lat = []
    for k in range(wire.MAX_ESTIMATE_SLOTS):
        name = slots[k] if k < len(slots) else f"slot{k}"
        m, pl = _messages(frames, wire.estimate_name(k))
        if not m.any():
            continue
        r, ph = columns.raw_and_physical(wire.estimate_name(k), pl)
        ek = counters.unwrap(r["EstCounter"], 16, int(k0[0]) if k0.size else None)
        si = np.stack([ek, ek + 1], axis=1).ravel()
        estimates[name] = Stream(si, np.stack([ph["EstPosition0"], ph["EstPosition1"]], axis=1).ravel(),
                                 np.stack([ph["EstVelocity0"], ph["EstVelocity1"]], axis=1).ravel(),
                                 np.repeat(r["EstStatus"].astype(np.uint8), 2), np.repeat(frames.t_ns[m], 2))
        if k == 0:  # bus-observed latency: estimate frame time minus its envelope frame's time
            pos = np.searchsorted(k0, ek)
            pos = np.clip(pos, 0, max(k0.size - 1, 0))
            ok = k0[pos] == ek if k0.size else np.zeros(ek.size, bool)
            lat = frames.t_ns[m][ok] - env_t[accepted][pos[ok]]
    # the board's own loop (ESTIMATE_BOARD, classic CAN): one sample every BOARD_ESTIMATE_EVERY frames
    m, pl = _messages(frames, "ESTIMATE_BOARD")
    if m.any():
        r, ph = columns.raw_and_physical("ESTIMATE_BOARD", pl)
        ek = counters.unwrap(r["EbCounter"], 16, int(k0[0]) if k0.size else None)
        order = np.argsort(ek, kind="stable")
        estimates["board" if "board" not in estimates else "ESTIMATE_BOARD"] = Stream(ek[order], ph["EbPosition"][order], ph["EbVelocity"][order],
                                    r["EbFlags"][order].astype(np.uint8), frames.t_ns[m][order])
    stats.update({"frames_total": int(len(frames)), "unknown_frames": int(np.count_nonzero(~np.isin(frames.id, list(_known_ids()))))})
    return Run(rate, idx, y_s, y_c, t_env, truth_stream, estimates, stats, np.asarray(lat, dtype=np.int64) if len(lat) else None,
               rec.metadata, rec.scenario_text()[1] if rec.scenario_text() else "", warnings, source)


def _known_ids():
    return {m.frame_id for m in wire.database().messages}


def _rate_from_times(k0: np.ndarray, t_ns: np.ndarray) -> float:
    if k0.size < 2:
        raise UsageError("recording: expected at least two ENVELOPE frames to estimate the sample rate, but got fewer")
    return float((k0[-1] - k0[0]) / ((t_ns[-1] - t_ns[0]) / 1e9))
