"""The C28x-model build: the same firmware with the 8-bit types 16 bits wide, as on the TMS320C28x.

The same scripted session (boot, CONTROL with CtlSeq wrapping, ~30 s of sampling at 10 and 5 kHz
with the on-board type III loop, EnvCounter (8 bits) wrapping hundreds of times, HbCounter
wrapping once, a bus without acknowledgement, a starved main loop that overflows the ring, a timed
run, unknown and malformed frames) runs through the normal build and the C28x-model build in
lockstep. Asserted exactly, no tolerance (both builds do the same integer and float32 operations in
the same order, with -ffp-contract=off): every frame is byte-identical between the builds and is
cantools' encoding of the values it carries (ENVELOPE: of the ADC codes fed in, at the right
counter, with cantools' E2E CRC); the float32 loop outputs are bitwise identical; no payload "byte"
ever held more than 8 bits.
"""

import numpy as np
import pytest

from hil import scenario
from hil.board import firmware
from hil.board.ffi import BoardFirmware
from hil.board.float32 import Float32Loop, coefficients
from hil.core.resolver import sample
from hil.protocol import wire

CTL = wire.frame_id("CONTROL")
ENV = wire.frame_id("ENVELOPE")
STEP_US = 1000  # a poll per millisecond of board time (board.c asks for one every 10 ms at least)
RING = 64  # HIL_BOARD_RING_FRAMES


class Session:
    """One build driven as the stand-in board drives it (poll, then the sample interrupts due),
    with the expected ENVELOPE payloads computed from the codes fed in."""

    def __init__(self, fw, codes_s, codes_c):
        self.fw, self.codes_s, self.codes_c = fw, codes_s, codes_c
        self.t_us = 0
        self.frames = []  # (t_us, id, payload)
        self.theta, self.omega = [], []
        self.expected_env = []  # payloads in the order the samples complete them, lost ones left out
        self.fed = 0  # codes consumed (the model's sample index; runs take consecutive codes)
        self.run_index = 0  # samples taken in the current run
        self.rate_hz = 10_000
        self.started_at_us = None

    def control(self, command, seq, **kw):
        self.fw.receive(CTL, wire.control_payload(command, "BOARD", seq=seq, **kw))

    def step(self, connected=True, main_loop=True, samples=None):
        self.t_us += STEP_US
        fw = self.fw
        fw.set_time_us(self.t_us)
        fw.poll()
        if fw.sampling and self.started_at_us is None:
            self.started_at_us, self.run_index = self.t_us, 0
            self.rate_hz = fw.sample_rate_hz
        if not fw.sampling:
            self.started_at_us = None
        elif samples is None:
            due = (self.t_us - self.started_at_us) * self.rate_hz // 1_000_000 + 1 - self.run_index
            samples = due - due % 2
        if fw.sampling and samples:
            fw.set_connected(connected)
            s = self.codes_s[self.fed:self.fed + samples]
            c = self.codes_c[self.fed:self.fed + samples]
            n, th, om = fw.run_samples(s, c, main_loop=main_loop)
            fw.set_connected(True)
            self.theta.append(th.copy())
            self.omega.append(om.copy())
            frames_done = [k for k in range(n) if (self.run_index + k) % 2 == 1]
            for j, k in enumerate(frames_done):
                lost = not connected or (not main_loop and j >= RING)
                if not lost:
                    # cantools' packing of the codes at the frame counter, with cantools' E2E CRC
                    self.expected_env.append(wire.envelope_payload(self.run_index + k - 1, (int(s[k - 1]), int(s[k])),
                                                                   (int(c[k - 1]), int(c[k]))))
            self.fed += n
            self.run_index += n
        self.frames += [(self.t_us, i, d) for i, d in fw.sent()]

    def run_for(self, seconds, **kw):
        for _ in range(int(seconds * 1e6) // STEP_US):
            self.step(**kw)


def _script(s: Session):
    s.step()
    s.control("CONFIGURE", 250, sample_rate_hz=10_000)
    s.control("START", 251)
    s.run_for(5.0)
    s.step(connected=False)  # nobody acknowledges: the step's frames are lost (TX_OVERFLOW)
    s.run_for(3.0)
    s.step(samples=2 * (RING + 36), main_loop=False)  # 100 frames at once: 36 find the ring full
    s.run_for(4.0)
    s.control("STOP", 252)
    s.run_for(0.5)
    s.control("RESET", 253)
    s.control("CONFIGURE", 254, sample_rate_hz=5_000, duration_s=2.0)
    s.control("START", 255)
    s.run_for(2.5)  # the timed run ends by itself after 10 000 samples
    s.fw.receive(0x555, b"\x01\x02\x03")  # not the board's: counted as unknown
    s.fw.receive(CTL, wire.control_payload("START", "BOARD", seq=9)[:6])  # CONTROL with DLC 6
    s.control("CONFIGURE", 0, sample_rate_hz=10_000)  # CtlSeq wrapped: 255 -> 0
    s.control("START", 1)
    s.run_for(15.0)


@pytest.fixture(scope="module")
def sessions():
    scn = scenario.load("paper-case1", ["resolver.adc.enabled=true"])
    m = sample(scn.resolver, scn.trajectory, 0, 340_000, scn.sample_rate_hz)
    codes_s, codes_c = m.code_s.astype(np.uint16), m.code_c.astype(np.uint16)
    codes_s[:4], codes_c[:4] = [0, 4095, 4095, 0], [4095, 0, 2048, 2047]  # the rails and mid-scale
    coeffs = coefficients(scn.demodulators["type3"], scn.sample_rate_hz)
    out = {}
    with BoardFirmware() as native, BoardFirmware(c28x_model=True) as c28x:
        for name, fw in (("native", native), ("c28x", c28x)):
            fw.set_time_us(0)
            fw.set_loop(coeffs)
            s = Session(fw, codes_s, codes_c)
            _script(s)
            s.wide_bytes = fw.wide_bytes
            s.uint8_size = fw.uint8_size
            out[name] = s
    return out


def test_the_model_is_in_force(sessions):
    assert sessions["native"].uint8_size == 1 and sessions["c28x"].uint8_size == 2


def test_frames_are_byte_identical_between_the_builds(sessions):
    a, b = sessions["native"].frames, sessions["c28x"].frames
    assert len(a) == len(b)
    diff = [(x, y) for x, y in zip(a, b) if x != y]
    assert not diff, f"{len(diff)} frames differ, first: native {diff[0][0]} vs c28x {diff[0][1]}"
    assert sessions["c28x"].wide_bytes == 0 and sessions["native"].wide_bytes == 0


def test_the_session_covers_the_wraps_and_faults(sessions):
    """The script reaches what the model could break: counters past 8 and 16 bits, lost frames."""
    frames = sessions["c28x"].frames
    hbs = [wire.decode(i, d)[1] for _, i, d in frames if i == wire.frame_id("HEARTBEAT_BOARD")]
    assert len(hbs) > 256 and [hb["HbCounter"] for hb in hbs[254:258]] == [254, 255, 0, 1]
    seqs = [hb["HbCtlSeq"] for hb in hbs]
    assert 255 in seqs and seqs[-1] == 1
    env = [wire.envelope_codes(d)[0] for _, i, d in frames if i == ENV]
    assert sum(1 for x, y in zip(env, env[1:]) if y < x) >= 4  # EnvCounter wrapped (and runs restarted)
    assert any(hb["HbFaults"] & wire.FAULTS["TX_OVERFLOW"] for hb in hbs)
    assert any(hb["HbState"] == wire.STATES["STOPPED"] for hb in hbs)


@pytest.mark.parametrize("build", ["native", "c28x"])
def test_every_frame_is_cantools_encoding_of_its_values(sessions, build):
    s = sessions[build]
    env = [d for _, i, d in s.frames if i == ENV]
    assert env == s.expected_env  # the codes fed in, at their counters, minus exactly the frames lost
    assert all(wire.envelope_valid(d) for d in env)  # the board's CRC (C) is cantools'
    for _, i, d in s.frames:
        name, raw = wire.decode(i, d, scaling=False)
        assert wire.encode(name, raw, scaling=False) == d, (name, d.hex())
    rx = [wire.decode(i, d)[1] for _, i, d in s.frames if i == wire.frame_id("STATUS_BOARD") and d[0] == wire.STATUS_PAGES["RX"]]
    assert rx[-1]["StUnknownFrames"] == 2  # the stray id and the short CONTROL, since the RESET


def test_loop_outputs_are_bitwise_identical_between_the_builds(sessions):
    th_a, th_b = np.concatenate(sessions["native"].theta), np.concatenate(sessions["c28x"].theta)
    om_a, om_b = np.concatenate(sessions["native"].omega), np.concatenate(sessions["c28x"].omega)
    assert th_a.size > 250_000  # ~28 s of sampling at 10 and 5 kHz
    assert np.array_equal(th_a.view(np.uint32), th_b.view(np.uint32))
    assert np.array_equal(om_a.view(np.uint32), om_b.view(np.uint32))
    assert np.count_nonzero(om_a) > 0.9 * om_a.size  # the loop really ran


def test_standalone_float32_loop_is_bitwise_identical_in_the_c28x_model():
    from hil import offline

    scn = scenario.load("paper-case2")
    sim = offline.simulate(scn, 0, 20_000)
    for name in ("type2", "type3"):
        a = Float32Loop(scn.demodulators[name], scn.sample_rate_hz).process(sim.y_s, sim.y_c)
        b = Float32Loop(scn.demodulators[name], scn.sample_rate_hz, c28x_model=True).process(sim.y_s, sim.y_c)
        assert np.array_equal(a.theta_rad, b.theta_rad) and np.array_equal(a.omega_rad_s, b.omega_rad_s), name


def test_c28x_model_build_is_hashed_apart(tmp_path):
    import shutil

    root = tmp_path / "firmware_stub"
    for d in ("include", "src", "generated", "host"):
        shutil.copytree(firmware.FIRMWARE_DIR / d, root / d)
    native = firmware.build(root)
    c28x = firmware.build(root, c28x_model=True)
    assert native != c28x and c28x.name.startswith("libhil_firmware-c28x-") and native.is_file() and c28x.is_file()
    assert firmware.build(root) == native and firmware.build(root, c28x_model=True) == c28x  # both cached


def test_reliance_on_8_bit_wrap_around_breaks_the_c28x_build(tmp_path):
    """A source that is right only if uint8_t wraps at 256 builds normally and fails in the model,
    as it would misbehave on the part (there (uint8_t)(255 + 1) is 256)."""
    import shutil

    root = tmp_path / "firmware_stub"
    for d in ("include", "src", "generated", "host"):
        shutil.copytree(firmware.FIRMWARE_DIR / d, root / d)
    (root / "src" / "wraps.c").write_text(
        "#include <stdint.h>\n"
        "typedef int counter_wraps_at_256[((uint8_t)(255u + 1u) == 0u) ? 1 : -1];\n"
        "int hil_wraps_probe(void) { return (int)sizeof(counter_wraps_at_256); }\n")
    assert firmware.build(root).is_file()
    with pytest.raises(firmware.FirmwareBuildError, match="counter_wraps_at_256"):
        firmware.build(root, c28x_model=True)
