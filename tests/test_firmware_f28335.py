"""The reference TMS320F28335 HAL and main.c (firmware_stub/f28335/), compiled here against the
project's stub of the device registers, in this machine's data model and in the C28x model
(8-bit types 16 bits wide), with the firmware's flags (-Wall -Wextra -Wconversion -Werror ...).

Off the part the registers are plain memory (f28335/regs_host.c), so a test can play the
peripherals: it loads the ADC result registers and calls the interrupt the HAL installed in the
PIE vector table, moves CPU timer 0, and acts as the eCAN (it transmits the pending mailboxes in
the eCAN's order, highest TPL first, then the highest-numbered, and delivers frames through the
acceptance filter). What this checks is the HAL's logic and its configuration values; the
register map itself is checked only against the documents (f28335_regs.h says which).
Everything asserted is exact: register values, frames byte for byte, integer microseconds.
"""

from __future__ import annotations

import ctypes
import subprocess

import numpy as np
import pytest

from hil import scenario
from hil.board import firmware
from hil.board.ffi import BoardFirmware
from hil.core.resolver import sample
from hil.protocol import wire

ROOT = firmware.FIRMWARE_DIR
F28 = ROOT / "f28335"
pytestmark = pytest.mark.skipif(not (F28 / "hal_f28335.c").is_file(), reason="the F28335 reference sources ship with the checkout only")

#: the portable firmware as the host build takes it (src/, generated/), with the F28335 HAL, main.c and
#: the registers as memory in place of the host HAL
SOURCES = [p for p in firmware.sources(ROOT) if p.parent.name != "host"] + [F28 / n for n in ("hal_f28335.c", "main.c", "regs_host.c")]
INCLUDES = ("include", "generated", "f28335")
MODELS = {"native": False, "c28x": True}
CTL = wire.frame_id("CONTROL")
ENV = wire.frame_id("ENVELOPE")
HB = wire.frame_id("HEARTBEAT_BOARD")
WRAP_US = 1 << 32

u16, u32 = ctypes.c_uint16, ctypes.c_uint32


def _words(cls_name, names, ctype):
    return type(cls_name, (ctypes.Structure,), {"_fields_": [(n, ctype) for n in names]})


class CpuTimer(ctypes.Structure):
    _fields_ = [("tim", u32), ("prd", u32), ("tcr", u16), ("rsvd0", u16), ("tpr", u16), ("tprh", u16)]


Ecan = _words("Ecan", ("canme", "canmd", "cantrs", "cantrr", "canta", "canaa", "canrmp", "canrml", "canrfp", "cangam", "canmc",
                       "canbtc", "canes", "cantec", "canrec", "cangif0", "cangim", "cangif1", "canmim", "canmil", "canopc",
                       "cantioc", "canrioc"), u32)
Mbox = _words("Mbox", ("msgid", "msgctrl", "mdl", "mdh"), u32)
GpioCtrl = _words("GpioCtrl", ("gpactrl", "gpaqsel1", "gpaqsel2", "gpamux1", "gpamux2", "gpadir", "gpapud"), u32)
PieGroup = _words("PieGroup", ("ier", "ifr"), u16)


class PieCtrl(ctypes.Structure):
    _fields_ = [("piectrl", u16), ("pieack", u16), ("group", PieGroup * 12)]


class Epwm(ctypes.Structure):
    _fields_ = [(n, u16) for n in ("tbctl", "tbsts", "tbphshr", "tbphs", "tbctr", "tbprd", "rsvd0", "cmpctl", "cmpahr", "cmpa", "cmpb")] + \
        [("rsvd1", u16 * 14)] + [(n, u16) for n in ("etsel", "etps", "etflg", "etclr")]


class Adc(ctypes.Structure):
    _fields_ = [(n, u16) for n in ("adctrl1", "adctrl2", "adcmaxconv", "adcchselseq1", "adcchselseq2", "adcchselseq3",
                                   "adcchselseq4", "adcaseqsr")] + [("adcresult", u16 * 16), ("adctrl3", u16), ("adcst", u16)]


class SysCtrl(ctypes.Structure):
    _fields_ = [("xclk", u16), ("pllsts", u16), ("rsvd0", u16 * 8)] + \
        [(n, u16) for n in ("hispcp", "lospcp", "pclkcr0", "pclkcr1", "lpmcr0", "rsvd1", "pclkcr3", "pllcr", "scsr", "wdcntr",
                            "rsvd2", "wdkey")] + [("rsvd3", u16 * 3), ("wdcr", u16)]


BLOCKS = {"f28_cputimer0": CpuTimer, "f28_ecana": Ecan, "f28_ecana_mbox": Mbox * 32, "f28_gpio_ctrl": GpioCtrl,
          "f28_pie_ctrl": PieCtrl, "f28_pie_vect": ctypes.c_void_p * 128, "f28_epwm1": Epwm, "f28_adc": Adc,
          "f28_sysctrl": SysCtrl, "f28_cpu_ier": u16, "f28_cpu_ifr": u16, "f28_cpu_intm": u16, "f28_cpu_eallow": u16}
SOCAEN, RST_SEQ1, CANMC_DBO = 0x0800, 0x4000, 0x0400


def _compile_cmd(c28x_model: bool, out, *extra) -> list[str]:
    return [firmware._compiler(), *firmware.CFLAGS, *firmware.model_flags(ROOT, c28x_model), *(f"-I{ROOT / d}" for d in INCLUDES),
            *extra, "-o", str(out)]


@pytest.fixture(scope="module", params=list(MODELS))
def lib(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"f28335-{request.param}") / "libf28335.so"
    done = subprocess.run([*_compile_cmd(MODELS[request.param], out), *map(str, SOURCES), *firmware.LIBS],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    lib = ctypes.CDLL(str(out))
    lib.hil_board_sizeof.restype = u32
    lib.hal_time_us.restype = u32
    lib.hal_can_send.argtypes = [u16, ctypes.c_void_p, ctypes.c_uint8 if request.param == "native" else u16]
    lib.hal_sample_timer_start.argtypes = [u32]
    for name in ("hil_board_poll", "hil_board_drain"):
        getattr(lib, name).argtypes = [ctypes.c_void_p]
    lib.model = request.param
    return lib


class Device:
    """The F28335's peripherals as the HAL sees them, played by the test."""

    def __init__(self, lib):
        self.lib = lib
        self.r = {name: t.in_dll(lib, name) for name, t in BLOCKS.items()}
        for name, t in BLOCKS.items():
            ctypes.memset(ctypes.addressof(self.r[name]), 0, ctypes.sizeof(t))  # power-on: a fresh device
        self.r["f28_cpu_intm"].value = 1
        self.board = ctypes.addressof(ctypes.c_char.in_dll(lib, "hil_board"))
        self.timer, self.can, self.mbox = self.r["f28_cputimer0"], self.r["f28_ecana"], self.r["f28_ecana_mbox"]
        self.adc, self.epwm = self.r["f28_adc"], self.r["f28_epwm1"]

    def start(self):
        self.lib.hil_start()  # main.c up to its main loop

    def set_time_us(self, t_us):
        self.timer.tim = ~t_us & 0xFFFFFFFF  # timer 0 counts down from PRD at 1 MHz

    def poll(self):
        self.lib.hil_board_poll(self.board)

    @property
    def sampling(self) -> bool:
        """SOCA enabled, and the interrupt can reach the CPU."""
        r = self.r
        return bool(self.epwm.etsel & SOCAEN) and bool(r["f28_pie_ctrl"].group[0].ier & 0x20) and \
            bool(r["f28_cpu_ier"].value & 1) and r["f28_cpu_intm"].value == 0

    @property
    def sample_rate_hz(self) -> float:
        """What ePWM1 triggers: SYSCLKOUT / (TBPRD + 1) / SOCAPRD."""
        return 150e6 / (self.epwm.tbprd + 1) / ((self.epwm.etps >> 8) & 3)

    def convert(self, code_sin, code_cos):
        """One SOCA: the conversion pair lands in ADCRESULT0/1 (left-justified), ADCINT is taken,
        and then the main loop has its turn (the drain part of a poll, as the host HAL does)."""
        self.adc.adcresult[0], self.adc.adcresult[1] = int(code_sin) << 4, int(code_cos) << 4
        ctypes.CFUNCTYPE(None)(self.r["f28_pie_vect"][37])()
        assert self.adc.adctrl2 & RST_SEQ1 and self.adc.adcst == 0x0010 and self.r["f28_pie_ctrl"].pieack == 1
        self.adc.adctrl2 &= ~RST_SEQ1  # self-clearing bits
        self.adc.adcst = self.r["f28_pie_ctrl"].pieack = 0
        self.lib.hil_board_drain(self.board)

    def transmit(self, limit=None) -> list[tuple[int, bytes]]:
        """The eCAN sends pending mailboxes, highest TPL first, then the highest-numbered."""
        assert self.can.canmc & CANMC_DBO  # payload byte 0 in MDL bits 7:0
        out = []
        while limit is None or len(out) < limit:
            pending = [n for n in range(32) if (self.can.cantrs & self.can.canme & ~self.can.canmd) >> n & 1]
            if not pending:
                break
            n = max(pending, key=lambda m: ((self.mbox[m].msgctrl >> 8) & 0x1F, m))
            mb = self.mbox[n]
            out.append(((mb.msgid >> 18) & 0x7FF, (mb.mdl | mb.mdh << 32).to_bytes(8, "little")[:mb.msgctrl & 0xF]))
            self.can.cantrs &= ~(1 << n)
            self.can.canta |= 1 << n
        return out

    def deliver(self, frame_id, data) -> bool:
        """A frame on the bus, as the eCAN stores it: in the highest-numbered enabled receive
        mailbox whose id matches exactly (AME = 0: no mask) and is free; a pending one with
        overwrite protection (CANOPC) passes it on to the next one down, one without is
        overwritten (CANRML). No matching mailbox: the acceptance filter drops it."""
        for n in range(31, -1, -1):
            mb, bit = self.mbox[n], 1 << n
            if not (self.can.canme & self.can.canmd & bit and not mb.msgid >> 30 & 1 and (mb.msgid >> 18) & 0x7FF == frame_id):
                continue
            if self.can.canrmp & bit:
                if self.can.canopc & bit:
                    continue
                self.can.canrml |= bit
            d = bytes(data) + bytes(8 - len(data))
            mb.msgctrl, mb.mdl, mb.mdh = len(data), int.from_bytes(d[:4], "little"), int.from_bytes(d[4:], "little")
            self.can.canrmp |= bit
            return True
        return False

    def receive(self):
        """hal_can_receive: (id, payload) or None."""
        ident, dlc = u16(), (ctypes.c_uint8 if self.lib.model == "native" else u16)()
        data = (type(dlc) * 8)()
        if not self.lib.hal_can_receive(ctypes.byref(ident), data, ctypes.byref(dlc)):
            return None
        return ident.value, bytes(data[:dlc.value])


@pytest.fixture
def dev(lib):
    d = Device(lib)
    d.set_time_us(0)
    d.start()
    return d


def test_main_and_hal_compile_with_each_on_board_loop(tmp_path):
    for c28x_model in MODELS.values():
        for loop in ("0", "2", "3"):
            cmd = _compile_cmd(c28x_model, tmp_path / "main.o", "-c", f"-DHIL_BOARD_LOOP={loop}")
            cmd = [c for c in cmd if c not in ("-shared", "-fPIC")] + [str(F28 / "main.c")]
            done = subprocess.run(cmd, capture_output=True, text=True)
            assert done.returncode == 0, done.stderr


def test_start_up_installs_the_sample_interrupt_last_and_leaves_sampling_off(dev):
    r = dev.r
    assert r["f28_pie_vect"][37] == ctypes.cast(dev.lib.hil_sample_isr, ctypes.c_void_p).value  # INT1.6, ADCINT
    assert r["f28_pie_ctrl"].piectrl == 1 and r["f28_pie_ctrl"].group[0].ier == 0x20 and r["f28_cpu_ier"].value == 1
    assert r["f28_cpu_intm"].value == 0 and r["f28_cpu_eallow"].value == 0  # interrupts on, protection restored
    assert not dev.epwm.etsel & SOCAEN  # READY, not sampling
    assert r["f28_sysctrl"].wdcr == 0x0068 and r["f28_sysctrl"].pllcr == 10 and (r["f28_sysctrl"].pllsts >> 7) & 3 == 2


def test_timer_0_counts_microseconds_over_the_full_32_bits(dev):
    t = dev.timer
    assert (t.tprh << 8 | t.tpr & 0xFF) + 1 == 150  # 150 SYSCLKOUT cycles per count: 1 us at 150 MHz
    assert t.prd == 0xFFFFFFFF and not t.tcr & 0x0010  # full period, running
    for tim, us in ((0xFFFFFFFF, 0), (0xFFFFFFFE, 1), (1, WRAP_US - 2), (0, WRAP_US - 1)):
        t.tim = tim
        assert dev.lib.hal_time_us() == us
    t.tim = 0
    before = dev.lib.hal_time_us()
    t.tim = t.prd  # the next count: TIM reloads PRD
    assert (dev.lib.hal_time_us() - before) % WRAP_US == 1  # one microsecond, not a jump


def test_uptime_and_heartbeat_across_the_timer_wrap(lib):
    """The board on the reference HAL, timer 0 moved 1 ms per poll from 0.35 s below its
    2^32 us wrap to 0.35 s past it: beats every 100 ms, uptime advancing 100 ms per beat."""
    d = Device(lib)
    d.set_time_us(WRAP_US - 355_000)
    d.start()  # start-up takes time: the ADC's power-up wait runs on timer 0
    start = WRAP_US - 1 - d.timer.tim  # the board read its clock at the end of start-up: uptime 0 here
    assert 5000 <= start - (WRAP_US - 355_000) < 6000
    d.poll()
    d.transmit()
    beats = []
    for t in range(start + 1000, start + 700_001, 1000):
        d.set_time_us(t)  # TIM passes 0 and reloads PRD on the way
        d.poll()
        beats += [(t, wire.decode(i, data)[1]) for i, data in d.transmit() if i == HB]
    assert beats[0][0] < WRAP_US < beats[-1][0] and len(beats) == 7
    assert [b[0] - a[0] for a, b in zip(beats, beats[1:])] == [100_000] * 6
    up_ms = [round(hb["HbUptime"] * 1000) for _, hb in beats]
    assert [b - a for a, b in zip(up_ms, up_ms[1:])] == [100] * 6
    assert [(t - start) // 1000 for t, _ in beats] == up_ms  # the board booted at `start`: uptime is time since


def test_can_bit_timing_is_1_mbit_s_with_the_sample_point_at_80_percent(dev):
    btc = dev.can.canbtc
    brp = (btc >> 16 & 0xFF) + 1
    tseg1, tseg2, sjw = (btc >> 3 & 0xF) + 1, (btc & 7) + 1, (btc >> 8 & 3) + 1
    quanta = 1 + tseg1 + tseg2
    assert 75e6 / (brp * quanta) == 1e6  # the eCAN's clock is SYSCLKOUT / 2 = 75 MHz
    assert (1 + tseg1) / quanta == 0.8 and (brp, tseg1, tseg2, sjw) == (5, 11, 3, 2)
    assert sjw <= min(4, tseg2) and not btc >> 7 & 1  # one sample per bit (SAM 0)
    mc = dev.can.canmc
    assert mc & 0x2000 and mc & 0x0400 and mc & 0x0080 and not mc & 0x1000  # eCAN mode, DBO, auto bus-on, CCR released
    assert dev.can.cantioc & 8 and dev.can.canrioc & 8
    assert (dev.r["f28_gpio_ctrl"].gpamux2 >> 28) == 0b0101  # GPIO30 CANRXA, GPIO31 CANTXA


def test_only_control_passes_the_acceptance_filter(dev):
    assert dev.can.canmd == 0xF and dev.can.canme == 0xF and dev.can.canopc == 0xE  # 0..3 receive, 1..3 protected
    assert all((dev.mbox[n].msgid >> 18) == CTL and not dev.mbox[n].msgid >> 30 & 1 for n in range(4))
    assert not dev.deliver(0x555, b"\x01")
    assert dev.deliver(CTL, wire.control_payload("START", "BOARD", seq=4))
    dev.poll()
    assert dev.sampling and dev.sample_rate_hz == 10_000 and not dev.can.canrmp & 1  # applied, mailbox freed


def test_control_frames_are_read_in_the_order_they_arrived(dev):
    """Four receive mailboxes hold frames that arrive between two reads; arrivals while they are
    being read still come out in order; a fifth frame with all four full overwrites (CANRML)."""
    frames = [(CTL, bytes([k]) * 8) for k in range(10)]
    assert dev.deliver(*frames[0]) and dev.deliver(*frames[1])
    got = [dev.receive()]
    assert dev.deliver(*frames[2]) and dev.deliver(*frames[3])
    got += [dev.receive(), dev.receive()]
    assert dev.deliver(*frames[4])
    while (f := dev.receive()) is not None:
        got.append(f)
    assert got == frames[:5] and not dev.can.canrml
    for f in frames[5:10]:  # five with nobody reading: the last overwrites mailbox 0
        dev.deliver(*f)
    assert dev.can.canrml == 1
    got = []
    while (f := dev.receive()) is not None:
        got.append(f)
    assert got == frames[5:8] + frames[9:10]


def test_frames_leave_in_the_order_sent_however_the_bus_lags(dev):
    """The eCAN sends by TPL, then mailbox number, not by age: the HAL ranks each frame below
    every pending one, so a backlog drains oldest first; a backlog the bus never clears refuses."""
    dev.transmit()

    def send(k):
        data = (ctypes.c_uint8 * 8)(*k.to_bytes(8, "little")) if dev.lib.model == "native" else (u16 * 8)(*k.to_bytes(8, "little"))
        return dev.lib.hal_can_send(0x300 + k % 16, data, 8)

    assert [send(k) for k in range(40)] == [0] * 28 + [-1] * 12  # 28 transmit mailboxes
    assert [int.from_bytes(d, "little") for _, d in dev.transmit()] == list(range(28))
    assert [send(k) for k in range(100, 120)] == [0] * 20  # TPL 31 .. 12
    got = [int.from_bytes(d, "little") for _, d in dev.transmit(limit=10)]
    assert [send(k) for k in range(200, 220)] == [0] * 12 + [-1] * 8  # TPL 11 .. 0, then none below the pending
    got += [int.from_bytes(d, "little") for _, d in dev.transmit()]
    assert got == list(range(100, 120)) + list(range(200, 212))
    assert send(300) == 0 and dev.mbox[31].msgctrl >> 8 == 31  # all sent: ranking restarts at the top


def test_sample_trigger_rates(dev):
    lib, e = dev.lib, dev.epwm
    assert e.tbprd == 14_999 and e.cmpa == 3750 and (e.etsel >> 8) & 7 == 4  # 10 kHz, SOCA at CTR = CMPA counting up
    assert dev.adc.adctrl3 & 1 and dev.adc.adcmaxconv == 0 and dev.adc.adcchselseq1 == 0  # one simultaneous pair, A0/B0
    assert dev.adc.adctrl2 & 0x0100 and dev.adc.adctrl2 & 0x0800  # started by SOCA, interrupt at each end of sequence
    for rate, divider in ((10_000, 1), (5_000, 2)):
        assert lib.hal_sample_timer_start(rate) == 0 and e.etsel & SOCAEN and (e.etps >> 8) & 3 == divider
        assert dev.sample_rate_hz == rate
        lib.hal_sample_timer_stop()
        assert not e.etsel & SOCAEN
    for rate in (0, 3333, 2500, 20_000, 7000):
        assert lib.hal_sample_timer_start(rate) == -1 and not e.etsel & SOCAEN


def _session(run_step):
    """CONFIGURE/START at 10 kHz, STOP, a timed 5 kHz run, RESET: the frames, (t_us, id, payload)."""
    steps = [((CTL, wire.control_payload("CONFIGURE", "BOARD", seq=1, sample_rate_hz=10_000)),
              (CTL, wire.control_payload("START", "BOARD", seq=2)))] + [()] * 1200 + \
        [((CTL, wire.control_payload("STOP", "BOARD", seq=3)), (CTL, wire.control_payload("CONFIGURE", "BOARD", seq=4,
                                                                                           sample_rate_hz=5000, duration_s=0.3)),
          (CTL, wire.control_payload("START", "BOARD", seq=5)))] + [()] * 500 + \
        [((CTL, wire.control_payload("RESET", "BOARD", seq=6)),)] + [()] * 200
    frames = []
    for k, rx in enumerate(steps):
        frames += [(k * 1000, i, d) for i, d in run_step(k * 1000, rx)]
    return frames


def test_the_board_on_the_reference_hal_sends_what_it_sends_on_the_host_hal(lib):
    """The same session on the F28335 HAL (this test as the peripherals) and on the host HAL:
    every frame the same, byte for byte, at the same step, in both data models."""
    scn = scenario.load("paper-case1", ["resolver.adc.enabled=true"])
    m = sample(scn.resolver, scn.trajectory, 0, 20_000, scn.sample_rate_hz)
    codes = (m.code_s.astype(np.uint16), m.code_c.astype(np.uint16))

    d = Device(lib)
    d.set_time_us(0)
    d.start()
    boot_us = WRAP_US - 1 - d.timer.tim  # where start-up left timer 0: the board's uptime 0
    fed = {"n": 0}

    def on_f28(t_us, rx):
        d.set_time_us(boot_us + t_us)
        for fid, data in rx:
            assert d.deliver(fid, data)
        d.poll()
        out = d.transmit()
        if d.sampling:
            for _ in range(round(d.sample_rate_hz / 1000)):  # the SOCs of one millisecond
                if not d.sampling:
                    break
                d.convert(codes[0][fed["n"]], codes[1][fed["n"]])
                fed["n"] += 1
            out += d.transmit()
        return out

    with BoardFirmware() as fw:
        fw.set_time_us(0)
        fed_host = {"n": 0}

        def on_host(t_us, rx):
            fw.set_time_us(t_us)
            for fid, data in rx:
                fw.receive(fid, data)
            fw.poll()
            out = fw.sent()
            if fw.sampling:
                k, n = fed_host["n"], fw.sample_rate_hz // 1000
                taken, _, _ = fw.run_samples(codes[0][k:k + n], codes[1][k:k + n])
                fed_host["n"] += taken
                out += fw.sent()
            return out

        host = _session(on_host)
    ref = _session(on_f28)
    assert fed["n"] == fed_host["n"] == 12_010 + 1500  # 1201 ms at 10 kHz, the 0.3 s timed run at 5 kHz
    assert sum(1 for _, i, _ in ref if i == ENV) == 13_510 // 2
    assert sum(1 for _, i, _ in ref if i == HB) == 20  # at 0, 100, ..., 1900 ms of the 1902 ms
    assert ref == host
