"""A bench recording decoded into a :class:`~hil.recording.model.Run`.

The frames come from the recording's ``/can/frames`` batches through
:mod:`hil.recording.mcap_io`; here they are decoded by the DBC
with numpy (:mod:`hil.protocol.columns`), ENVELOPE's E2E CRC checked for all of them at once
(:mod:`hil.protocol.e2e`), sequence-checked, and matched with the scenario the recording carries as
an attachment (which gives the exact truth for every sample).

The sequence check is the live demodulator's own (:class:`hil.protocol.sequence.Sequence`), fed
what the demodulator is fed in the order it came: the ENVELOPE frames, the CONTROL frames it obeys
(START, RESET, STOP, CONFIGURE, for DEMOD or all) and the sender's STATUS pages with its frame
counts. So the counts here (received, processed, lost, duplicated, out of order, corrupt,
unconfirmed, reordered) are the ones a demodulator that heard the same frames reports. The 8-bit
EnvCounter is unwrapped by receive time at the recording's sample rate, and near the first TRUTH
frame's 32-bit index when nothing else says where the stream starts; ESTIMATE's 16-bit counters
are unwrapped against the previous one.

A recording made with the ENVELOPE layout before the E2E protection (a 16-bit sample counter, no
CRC) carries that DBC as its attachment: it is refused with a one-line error, not mis-decoded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hil import scenario as scenario_mod
from hil.errors import UsageError
from hil.protocol import columns, counters, e2e, sequence, wire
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


def _standard(frames: Frames) -> np.ndarray:
    return (frames.flags & (framebatch.FLAG_EXTENDED | framebatch.FLAG_ERROR)) == 0


def _messages(frames: Frames, name: str):
    fid = wire.frame_id(name)
    mask = (frames.id == fid) & _standard(frames)
    p = frames.payloads(mask, wire.message(name).length)
    if p.shape[1] < wire.message(name).length:  # every frame in the file shorter than the message
        p = np.pad(p, ((0, 0), (0, wire.message(name).length - p.shape[1])))
    return mask, p


def check_envelope_layout(rec: Recording) -> None:
    """UsageError when the recording carries a DBC whose ENVELOPE is not this one's (the layout
    before the E2E protection: a 16-bit sample counter in bytes 0-1, no CRC)."""
    dbc = rec.attachments.get("hil.dbc")
    if dbc is None or wire.envelope_layout_matches(dbc.decode("utf-8", "replace")):
        return
    raise UsageError(f"{rec.path}: uses the old ENVELOPE layout (a 16-bit sample counter, no CRC, by its attached hil.dbc); "
                     "expected the E2E-protected layout of this hil (docs/wire-integrity.md)")


@dataclass
class EnvelopeSequence:
    """What the sequence check made of a recording's ENVELOPE frames (the last run of it)."""

    position: np.ndarray  # positions, among the recording's ENVELOPE frames, of the frames processed, in order
    frame: np.ndarray  # their full frame indices
    counts: dict  # hil.protocol.sequence.Sequence.summary()
    runs: int  # runs begun by START / RESET / CONFIGURE (0: none seen)


def _control_events(frames: Frames, where: np.ndarray) -> list:
    """(position, command, rate Hz) of the CONTROL frames the demodulator obeys (target ALL or DEMOD)."""
    if where.size == 0:
        return []
    v = columns.raw_columns(wire.CONTROL, frames.payloads(where, wire.message(wire.CONTROL).length))
    names = {c: n for n, c in wire.COMMANDS.items()}
    demod = wire.NODE_IDS["DEMOD"]
    return [(int(g), names.get(int(c)), float(r)) for g, c, tgt, r in zip(where, v["CtlCommand"], v["CtlTarget"], v["CtlSampleRateHz"])
            if int(tgt) in (0, demod) and int(c) in names]


def _sender_events(frames: Frames, where: np.ndarray) -> list:
    """(position, node, sent, lost) of the senders' STATUS pages 0 (StFramesSent) and 2 (StFramesLost)."""
    out = []
    by_id = {wire.frame_id(wire.status_name(n)): n for n in ("SIM", "BOARD")}
    for g in where.tolist():
        page = int(frames.data[g, 0])
        if page not in (wire.STATUS_PAGES["TX"], wire.STATUS_PAGES["LOSS"]):
            continue
        got = wire.decode(int(frames.id[g]), bytes(frames.data[g, :frames.length[g]]))
        if got is None:
            continue
        v = got[1]
        out.append((g, by_id[int(frames.id[g])], int(v["StFramesSent"]) if "StFramesSent" in v else None,
                    int(v["StFramesLost"]) if "StFramesLost" in v else None))
    return out


def envelope_sequence(frames: Frames, sample_rate_hz: float | None, anchor_frame: int | None = None) -> EnvelopeSequence:
    """Run the demodulator's sequence check (:class:`hil.protocol.sequence.Sequence`) over a
    recording's frames, in their order: ENVELOPE frames (intact: classic, DLC 8, CRC right), the
    CONTROL frames the demodulator obeys, the senders' STATUS counts. A START, RESET or a CONFIGURE
    that changes the rate begins a new run, as in the node; the last run with frames processed is
    what is returned. ``sample_rate_hz`` None: the counter alone unwraps (no time)."""
    std = _standard(frames)
    env_at = np.flatnonzero((frames.id == wire.frame_id(wire.ENVELOPE)) & std)
    payload = frames.payloads(env_at, e2e.PAYLOAD_BYTES)
    if payload.shape[1] < e2e.PAYLOAD_BYTES:
        payload = np.pad(payload, ((0, 0), (0, e2e.PAYLOAD_BYTES - payload.shape[1])))
    valid = e2e.valid_rows(payload, frames.length[env_at], wire.envelope_data_id()) & ((frames.flags[env_at] & framebatch.FLAG_FD) == 0)
    counter = columns.raw_columns(wire.ENVELOPE, payload)["EnvCounter"]
    t = frames.t_ns[env_at]
    ctl_at = np.flatnonzero((frames.id == wire.frame_id(wire.CONTROL)) & std & (frames.length == wire.message(wire.CONTROL).length))
    st_ids = [wire.frame_id(wire.status_name(n)) for n in ("SIM", "BOARD")]
    st_at = np.flatnonzero(np.isin(frames.id, st_ids) & std & (frames.length == 8))
    events = sorted([(g, "control", (cmd, rate)) for g, cmd, rate in _control_events(frames, ctl_at)]
                    + [(g, "sender", (node, sent, lost)) for g, node, sent, lost in _sender_events(frames, st_at)])

    rate = sample_rate_hz
    bits = wire.envelope_counter_bits()

    def period(r):
        return None if r is None else wire.SAMPLES_PER_ENVELOPE * 1e9 / r

    seq = sequence.Sequence(period(rate), bits, None, anchor_frame)
    done = None  # (positions, frames, counts) of the last finished run with frames processed
    parts: list = []
    runs = 0
    k = 0

    def finish():
        nonlocal done, parts
        if parts and sum(p[0].size for p in parts):
            done = (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), seq.summary())
        parts = []

    for g, kind, arg in events:
        j = int(np.searchsorted(env_at, g))
        if j > k:
            parts.append(seq.offer_many(t[k:j], counter[k:j], valid[k:j], k)[:2])
            k = j
        if kind == "sender":
            node, sent, lost = arg
            before = seq.realigned
            rel = seq.sender_report(node, sent=sent, lost=lost, t_ns=int(frames.t_ns[g]))
            if seq.realigned != before:  # the sender's count placed a stream joined mid-run: this run's frames move
                parts = [(p[0], p[1] + (seq.realigned - before)) for p in parts]
            if rel:
                parts.append((np.array([r.item for r in rel], np.int64), np.array([r.frame for r in rel], np.int64)))
            continue
        cmd, new_rate = arg
        if cmd in ("START", "RESET"):
            finish()
            runs += 1
            seq.restart(0 if cmd == "START" else None)
        elif cmd == "STOP":
            seq.stop()
        elif cmd == "CONFIGURE" and new_rate and new_rate != rate and seq.configure_allowed():
            finish()
            runs += 1
            rate = new_rate
            seq = sequence.Sequence(period(rate), bits, None, anchor_frame)
    if k < env_at.size:
        parts.append(seq.offer_many(t[k:], counter[k:], valid[k:], k)[:2])
    this_run = bool(parts and sum(p[0].size for p in parts))
    if this_run or done is None:
        pos = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
        fr = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
        return EnvelopeSequence(pos, fr, seq.summary(), runs)
    return EnvelopeSequence(done[0], done[1], done[2], runs)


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
    check_envelope_layout(rec)
    # envelope
    env_mask, env_payload = _messages(frames, wire.ENVELOPE)
    if not env_mask.any():
        raise UsageError(f"{rec.path}: expected ENVELOPE frames (0x{wire.frame_id(wire.ENVELOPE):03x}), but the recording has none")
    env_t_all = frames.t_ns[env_mask]
    raw = columns.raw_columns(wire.ENVELOPE, env_payload)
    # truth (32-bit counters) says where a stream without START starts (the 8-bit counter cannot)
    tr_mask, tr_payload = _messages(frames, wire.TRUTH)
    truth_rec = None
    if tr_mask.any():
        tr, phys = columns.raw_and_physical(wire.TRUTH, tr_payload)
        tk = tr["TruthCounter"].astype(np.int64)
        tk_full = counters.unwrap(tk, 32)
        truth_rec = (np.concatenate([tk_full, tk_full + 1]), np.concatenate([phys["TruthTheta0"], phys["TruthTheta1"]]),
                     np.concatenate([phys["TruthOmega0"], phys["TruthOmega1"]]))
    anchor = _anchor_frame(frames, truth_rec)
    rate = scn.sample_rate_hz if scn is not None else _metadata_rate(rec, warnings)
    es = envelope_sequence(frames, rate, anchor)
    if es.runs > 1:
        warnings.append(f"the recording holds {es.runs} runs (START / RESET): the last one with envelope frames is decoded")
    accepted = es.position
    # samples of the processed frames, in order
    k0 = es.frame * wire.SAMPLES_PER_ENVELOPE
    env_t = env_t_all[accepted]
    idx = np.stack([k0, k0 + 1], axis=1).ravel()
    codes_s = np.stack([raw["Sin0"][accepted], raw["Sin1"][accepted]], axis=1).ravel()
    codes_c = np.stack([raw["Cos0"][accepted], raw["Cos1"][accepted]], axis=1).ravel()
    scale, offset = wire.envelope_lsb_v()
    y_s, y_c = codes_s * scale + offset, codes_c * scale + offset
    t_env = np.repeat(env_t, 2)
    if rate is None:
        rate = _rate_from_times(k0, env_t)
        warnings.append(f"no scenario in the recording: sample rate {rate:.6g} Hz estimated from arrival times")
    stats = {**es.counts, "first_index": int(k0[0]) if k0.size else None, "last_index": int(k0[-1]) if k0.size else None}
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
            lat = frames.t_ns[m][ok] - env_t[pos[ok]]
    # the board's own loop (ESTIMATE_BOARD, classic CAN): one sample every BOARD_ESTIMATE_EVERY frames
    m, pl = _messages(frames, "ESTIMATE_BOARD")
    if m.any():
        r, ph = columns.raw_and_physical("ESTIMATE_BOARD", pl)
        ek = counters.unwrap(r["EbCounter"], 16, int(k0[0]) if k0.size else None)
        order = np.argsort(ek, kind="stable")
        estimates["board" if "board" not in estimates else "ESTIMATE_BOARD"] = Stream(ek[order], ph["EbPosition"][order], ph["EbVelocity"][order],
                                    r["EbFlags"][order].astype(np.uint8), frames.t_ns[m][order])
    stats.update(id_counts(frames))
    return Run(rate, idx, y_s, y_c, t_env, truth_stream, estimates, stats, np.asarray(lat, dtype=np.int64) if len(lat) else None,
               rec.metadata, rec.scenario_text()[1] if rec.scenario_text() else "", warnings, source)


def _anchor_frame(frames: Frames, truth_rec) -> int | None:
    """Where the ENVELOPE stream is, for a recording with no START before it: the frame of the
    first TRUTH frame's 32-bit sample index; else of the first ESTIMATE_k's 16-bit one (the live
    demodulator's own count, which replay compares with) or ESTIMATE_BOARD's (the board's); else
    none (the first counter is taken as it is). The 8-bit EnvCounter is then unwrapped near it."""
    if truth_rec is not None:
        return int(truth_rec[0][0]) // wire.SAMPLES_PER_ENVELOPE
    std = _standard(frames)
    est_ids = [wire.frame_id(wire.estimate_name(k)) for k in range(wire.MAX_ESTIMATE_SLOTS)]
    for ids, name, signal, offset in ((est_ids, wire.estimate_name(0), "EstCounter", 0),
                                      ([wire.frame_id("ESTIMATE_BOARD")], "ESTIMATE_BOARD", "EbCounter", 1)):
        at = np.flatnonzero(np.isin(frames.id, ids) & std & (frames.length == wire.message(name).length))
        if at.size:
            c = int(columns.raw_columns(name, frames.payloads(at[:1], wire.message(name).length))[signal][0])
            return (c - offset) // wire.SAMPLES_PER_ENVELOPE
    return None


def _known_ids():
    return {m.frame_id for m in wire.database().messages}


def id_counts(frames: Frames) -> dict:
    """Frames in all, those that are no DBC message (:func:`hil.protocol.wire.unknown_id`: an id
    the DBC does not define, or a 29-bit one; error frames are neither), and frames per id."""
    err = (frames.flags & framebatch.FLAG_ERROR) != 0
    ext = (frames.flags & framebatch.FLAG_EXTENDED) != 0
    unknown = ~err & (ext | ~np.isin(frames.id, list(_known_ids())))
    ids, n = np.unique(frames.id[~err & ~ext], return_counts=True)
    by_id = {f"0x{int(i):03x}": int(c) for i, c in zip(ids, n)}
    if ext.any():
        by_id["extended"] = int(np.count_nonzero(ext & ~err))
    return {"frames_total": int(len(frames)), "unknown_frames": int(np.count_nonzero(unknown)), "frames_by_id": by_id}


def _metadata_rate(rec: Recording, warnings: list) -> float | None:
    """The sample rate the recording's metadata states, when it is a rate (> 0, finite); else None
    (a damaged value is a warning: the rate is then estimated from the frames)."""
    meta = rec.metadata.get("scenario", {})
    text = meta.get("sample_rate_hz") if isinstance(meta, dict) else None
    if not text:
        return None
    try:
        rate = float(text)
    except (TypeError, ValueError):
        rate = float("nan")
    if math.isfinite(rate) and rate > 0:
        return rate
    warnings.append(f"metadata scenario.sample_rate_hz is not a rate ({str(text)[:40]!r}): ignored")
    return None


def _rate_from_times(k0: np.ndarray, t_ns: np.ndarray) -> float:
    if k0.size < 2:
        raise UsageError("recording: expected at least two ENVELOPE frames to estimate the sample rate, but got fewer")
    dt_s = (int(t_ns[-1]) - int(t_ns[0])) / 1e9
    rate = float(int(k0[-1]) - int(k0[0])) / dt_s if dt_s > 0 else float("nan")
    if not (math.isfinite(rate) and rate > 0):
        raise UsageError(f"recording: expected ENVELOPE frames spread over time to estimate the sample rate (no scenario in it), "
                         f"but got {k0.size} frames over {dt_s:.6g} s")
    return rate
