"""The ATmega128's fuse bytes: what they mean, and whether they suit the robot's clock.

The low fuse picks the clock source (CKSEL3..0) and its start-up (SUT1..0, with CKSEL0 for a
crystal) and the brown-out detector; the high fuse's CKOPT picks the crystal oscillator's full
swing, which a crystal above 8 MHz needs; the extended fuse's M103C, when programmed, turns the
chip into an ATmega103 the firmware does not run on. A fuse bit reads 0 when programmed.

`problems(robot, fuses)` lists every reason the fuses do not suit `mcu.f_cpu_hz` (empty when
they do); `describe(fuses)` says in words what they set.
"""
from __future__ import annotations

# Crystal classes (CKSEL3..1) with CKOPT unprogrammed: the frequency range each is for, Hz.
_CRYSTAL_RANGE_HZ = {0b101: (400_000, 900_000), 0b110: (900_000, 3_000_000), 0b111: (3_000_000, 8_000_000)}
CRYSTAL_NO_CKOPT_MAX_HZ = 8_000_000
CRYSTAL_MAX_HZ = 16_000_000
# Calibrated internal RC oscillator (CKSEL 0001..0100): 1, 2, 4, 8 MHz.
_INTERNAL_RC_HZ = {0b0001: 1_000_000, 0b0010: 2_000_000, 0b0011: 4_000_000, 0b0100: 8_000_000}
# Crystal start-up (CKSEL0, SUT1..0): the three a crystal wants (16K CK), the others a resonator's.
_CRYSTAL_STARTUP = {(1, 0b01): "16K CK (brown-out detection on)", (1, 0b10): "16K CK + 4.1 ms",
                    (1, 0b11): "16K CK + 65 ms (slowly rising power)"}

LFUSE_BODLEVEL, LFUSE_BODEN = 0x80, 0x40
HFUSE_SPIEN, HFUSE_CKOPT, HFUSE_EESAVE, HFUSE_JTAGEN = 0x20, 0x10, 0x08, 0x40
EFUSE_M103C = 0x02


def _programmed(byte: int, bit: int) -> bool:
    return not byte & bit


def clock_source(lfuse: int, hfuse: int) -> str:
    """The clock the low fuse (with CKOPT) selects, in words."""
    cksel = lfuse & 0x0F
    ckopt = _programmed(hfuse, HFUSE_CKOPT)
    if cksel == 0:
        return "an external clock on XTAL1"
    if cksel in _INTERNAL_RC_HZ:
        return f"the internal RC oscillator at {_INTERNAL_RC_HZ[cksel] / 1e6:g} MHz"
    if 0b0101 <= cksel <= 0b1000:
        return "an external RC oscillator"
    if cksel == 0b1001:
        return "a 32 kHz watch crystal"
    cls = cksel >> 1
    if ckopt:
        return f"a crystal, full swing (CKOPT programmed): 1 .. {CRYSTAL_MAX_HZ / 1e6:g} MHz"
    lo, hi = _CRYSTAL_RANGE_HZ[cls]
    return f"a crystal, low swing (CKOPT unprogrammed): {lo / 1e6:g} .. {hi / 1e6:g} MHz"


def problems(f_cpu_hz: int, fuses: dict) -> list[str]:
    """Why the fuses do not suit a clock of f_cpu_hz from a crystal (empty when they do)."""
    lfuse, hfuse, efuse = fuses["lfuse"], fuses["hfuse"], fuses["efuse"]
    cksel = lfuse & 0x0F
    out = []
    mhz = f"{f_cpu_hz / 1e6:g} MHz"
    if cksel == 0:
        pass                                   # an external clock: the oscillator fuses do not apply
    elif cksel < 0b1010:
        out.append(f"lfuse 0x{lfuse:02X} selects {clock_source(lfuse, hfuse)}, not the crystal mcu.f_cpu_hz "
                   f"{mhz} needs (CKSEL 1010..1111, e.g. lfuse 0x3F)")
    else:
        ckopt = _programmed(hfuse, HFUSE_CKOPT)
        if not ckopt and f_cpu_hz > CRYSTAL_NO_CKOPT_MAX_HZ:
            out.append(f"hfuse 0x{hfuse:02X} leaves CKOPT unprogrammed: the oscillator's low swing is for crystals "
                       f"up to {CRYSTAL_NO_CKOPT_MAX_HZ / 1e6:g} MHz, not {mhz} (clear bit 4, e.g. hfuse "
                       f"0x{hfuse & ~HFUSE_CKOPT & 0xFF:02X})")
        elif not ckopt:
            lo, hi = _CRYSTAL_RANGE_HZ[cksel >> 1]
            if not lo <= f_cpu_hz <= hi:
                out.append(f"lfuse 0x{lfuse:02X} selects {clock_source(lfuse, hfuse)}, not {mhz}")
        if (cksel & 1, (lfuse >> 4) & 0b11) not in _CRYSTAL_STARTUP:
            out.append(f"lfuse 0x{lfuse:02X} sets a ceramic resonator's start-up (CKSEL0 {cksel & 1}, SUT "
                       f"{(lfuse >> 4) & 0b11:02b}), too short for a crystal (CKSEL0 1 with SUT 01, 10 or 11, "
                       "e.g. lfuse 0x3F)")
    if not _programmed(hfuse, HFUSE_SPIEN):
        out.append(f"hfuse 0x{hfuse:02X} unprograms SPIEN: the chip could no longer be programmed over ISP")
    if _programmed(efuse, EFUSE_M103C):
        out.append(f"efuse 0x{efuse:02X} programs M103C: the chip would run as an ATmega103, whose memory map "
                   "and missing Timer3/USART1 the firmware does not run on (e.g. efuse 0xFF)")
    return out


def describe(fuses: dict) -> list[str]:
    """One line per fuse byte: what it sets."""
    lfuse, hfuse, efuse = fuses["lfuse"], fuses["hfuse"], fuses["efuse"]
    start = _CRYSTAL_STARTUP.get(((lfuse & 0x0F) & 1, (lfuse >> 4) & 0b11))
    bod = ("brown-out detection at " + ("4.0 V" if _programmed(lfuse, LFUSE_BODLEVEL) else "2.7 V")
           if _programmed(lfuse, LFUSE_BODEN) else "brown-out detection off")
    lines = [f"lfuse 0x{lfuse:02X}: {clock_source(lfuse, hfuse)}"
             + (f", start-up {start}" if start and (lfuse & 0x0F) >= 0b1010 else "") + f"; {bod}",
             f"hfuse 0x{hfuse:02X}: CKOPT {'programmed' if _programmed(hfuse, HFUSE_CKOPT) else 'unprogrammed'}, "
             f"EESAVE {'on (a chip erase keeps the EEPROM)' if _programmed(hfuse, HFUSE_EESAVE) else 'off'}, "
             f"JTAG {'on' if _programmed(hfuse, HFUSE_JTAGEN) else 'off'}, "
             f"SPIEN {'on' if _programmed(hfuse, HFUSE_SPIEN) else 'off'}",
             f"efuse 0x{efuse:02X}: M103C {'on (ATmega103 mode)' if _programmed(efuse, EFUSE_M103C) else 'off'}"]
    return lines
