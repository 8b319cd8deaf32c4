"""The fuse bytes of each MCU part: what they mean, and whether they suit the robot's clock.

Each part module holds its fuse layout as data (`Part.fuse_fields`); this module reads fields by
name (`value`, `programmed`) and knows what the values mean on each part it checks:

- ATmega128: the low fuse picks the clock source (CKSEL3..0) and its start-up (SUT1..0, with
  CKSEL0 for a crystal) and the brown-out detector; the high fuse's CKOPT picks the crystal
  oscillator's full swing, which a crystal above 8 MHz needs; the extended fuse's M103C, when
  programmed, turns the chip into an ATmega103 the firmware does not run on.
- ATmega2560: the low fuse picks the clock source (CKSEL3..0: a low-power crystal oscillator
  in three ranges up to 16 MHz, or a full-swing one), its start-up (SUT1..0, CKSEL0) and CKDIV8,
  which divides the clock by 8; the high fuse holds SPIEN, EESAVE, JTAGEN, OCDEN, WDTON and the
  boot section (BOOTSZ, BOOTRST); the extended fuse the brown-out level (BODLEVEL2..0).

A fuse bit reads 0 when programmed. `problems(f_cpu_hz, fuses, part)` lists every reason the
fuses do not suit a crystal of `mcu.f_cpu_hz` (empty when they do); `describe(fuses, part)`
says in words what they set. A part this module has no checks for is judged by its module's
default fuses only (any other value is a problem).
"""
from __future__ import annotations

from .. import mcu

# Crystal classes (CKSEL3..1) with CKOPT unprogrammed: the frequency range each is for, Hz.
_CRYSTAL_RANGE_HZ = {0b101: (400_000, 900_000), 0b110: (900_000, 3_000_000), 0b111: (3_000_000, 8_000_000)}
CRYSTAL_NO_CKOPT_MAX_HZ = 8_000_000
CRYSTAL_MAX_HZ = 16_000_000
# Calibrated internal RC oscillator (CKSEL 0001..0100): 1, 2, 4, 8 MHz.
_INTERNAL_RC_HZ = {0b0001: 1_000_000, 0b0010: 2_000_000, 0b0011: 4_000_000, 0b0100: 8_000_000}
# Crystal start-up (CKSEL0, SUT1..0): the three a crystal wants (16K CK), the others a resonator's.
_CRYSTAL_STARTUP = {(1, 0b01): "16K CK (brown-out detection on)", (1, 0b10): "16K CK + 4.1 ms",
                    (1, 0b11): "16K CK + 65 ms (slowly rising power)"}



def field_of(part: mcu.Part, name: str) -> tuple[str, int]:
    """(fuse, mask) of the field `name` ("CKSEL") in the part's layout."""
    for fuse, fields in part.fuse_fields.items():
        for n, mask in fields:
            if n == name:
                return fuse, mask
    raise KeyError(f"{part.title} has no fuse field {name}")


def value(part: mcu.Part, fuses: dict, name: str) -> int:
    """The field's value, shifted down (CKSEL 0..15)."""
    fuse, mask = field_of(part, name)
    return (fuses[fuse] & mask) >> ((mask & -mask).bit_length() - 1)


def programmed(part: mcu.Part, fuses: dict, name: str) -> bool:
    """Whether a one-bit field is programmed (reads 0)."""
    return value(part, fuses, name) == 0


def boot_bytes(part: mcu.Part, fuses: dict) -> int:
    """The boot section BOOTSZ selects: the largest at 00, halved for each step up."""
    return part.boot_max_bytes >> value(part, fuses, "BOOTSZ")


_M128 = mcu.part("atmega128")
LFUSE_BODLEVEL, LFUSE_BODEN = field_of(_M128, "BODLEVEL")[1], field_of(_M128, "BODEN")[1]
HFUSE_SPIEN, HFUSE_CKOPT = field_of(_M128, "SPIEN")[1], field_of(_M128, "CKOPT")[1]
HFUSE_EESAVE, HFUSE_JTAGEN = field_of(_M128, "EESAVE")[1], field_of(_M128, "JTAGEN")[1]
EFUSE_M103C = field_of(_M128, "M103C")[1]


def _programmed(byte: int, bit: int) -> bool:
    return not byte & bit


def clock_source(lfuse: int, hfuse: int) -> str:
    """The clock the ATmega128's low fuse (with CKOPT) selects, in words."""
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


def problems(f_cpu_hz: int, fuses: dict, part: mcu.Part | None = None) -> list[str]:
    """Why the fuses do not suit a clock of f_cpu_hz from a crystal on `part` (the default part
    when None): empty when they do."""
    part = part or mcu.default()
    if part.name == "atmega2560":
        return _problems_m2560(part, f_cpu_hz, fuses)
    if part.name != "atmega128":
        return [f"{n} 0x{v:02X} is not the {part.title}'s 0x{part.fuses[n]:02X}, and omnigen checks the "
                f"{part.title}'s fuse bits only as those defaults" for n, v in fuses.items() if v != part.fuses[n]]
    return _problems_m128(f_cpu_hz, fuses)


def _problems_m128(f_cpu_hz: int, fuses: dict) -> list[str]:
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


# Fuses that take pins from the firmware while programmed: (field, its pins, what they become).
# JTAGEN (both parts): PF4..PF7 are the JTAG port (TCK, TMS, TDO, TDI), their port and ADC
# function overridden and pull-ups on; a chip fresh from the factory has it programmed (hfuse
# 0x99), the shipped fuses do not. CKOUT (the ATmega2560's low fuse): PE7 drives the clock out.
PIN_FUSES = (("JTAGEN", ("PF4", "PF5", "PF6", "PF7"), "the JTAG port (TCK, TMS, TDO, TDI)"),
             ("CKOUT", ("PE7",), "the clock output CLKO"))


def pin_problems(fuses: dict, part: mcu.Part, used: dict[str, str]) -> list[str]:
    """Why the fuses take a pin the robot uses (`used`: {port pin: signal}): empty when none."""
    out = []
    for name, pins, what in PIN_FUSES:
        try:
            fuse, mask = field_of(part, name)
        except KeyError:                   # the part has no such fuse
            continue
        taken = [f"{used[p]} on {p}" for p in pins if p in used]
        if taken and not fuses[fuse] & mask:
            become = f"{pins[0]}..{pins[-1]} become" if len(pins) > 1 else f"{pins[0]} becomes"
            out.append(f"{fuse} 0x{fuses[fuse]:02X} programs {name}: {become} {what}, not {', '.join(taken)} "
                       f"(unprogram it, e.g. {fuse} 0x{fuses[fuse] | mask:02X}, or move the signal to another pin)")
    return out


def describe(fuses: dict, part: mcu.Part | None = None) -> list[str]:
    """One line per fuse byte: what it sets on `part` (the default part when None)."""
    part = part or mcu.default()
    if part.name == "atmega2560":
        return _describe_m2560(part, fuses)
    if part.name != "atmega128":
        return [f"{n} 0x{v:02X}" + (" (the part's default)" if v == part.fuses[n] else "") for n, v in fuses.items()]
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


# ---- ATmega2560 ---------------------------------------------------------------------------------
# Low-power crystal oscillator (CKSEL3..1 100..111): the range each is for, Hz; 100 is for ceramic
# resonators only. The full-swing one (CKSEL3..1 011) runs any crystal the part is rated for.
_M2560_LOW_POWER_HZ = {0b100: (400_000, 900_000), 0b101: (900_000, 3_000_000), 0b110: (3_000_000, 8_000_000),
                       0b111: (8_000_000, 16_000_000)}
_M2560_FULL_SWING_HZ = (400_000, 16_000_000)


def _m2560_crystal_range(cksel: int) -> tuple[int, int] | None:
    if cksel >> 1 == 0b011:
        return _M2560_FULL_SWING_HZ
    return _M2560_LOW_POWER_HZ.get(cksel >> 1) if cksel >> 1 != 0b100 else None


def clock_source_m2560(cksel: int) -> str:
    """The clock the ATmega2560's CKSEL3..0 selects, in words."""
    if cksel == 0:
        return "an external clock on XTAL1"
    if cksel == 0b0010:
        return "the calibrated internal RC oscillator at 8 MHz"
    if cksel == 0b0011:
        return "the internal 128 kHz RC oscillator"
    if cksel in (0b0100, 0b0101):
        return "a 32 kHz watch crystal"
    if cksel == 0b0001:
        return "a reserved clock setting"
    if cksel >> 1 == 0b011:
        lo, hi = _M2560_FULL_SWING_HZ
        return f"a crystal, full swing: {lo / 1e6:g} .. {hi / 1e6:g} MHz"
    lo, hi = _M2560_LOW_POWER_HZ[cksel >> 1]
    what = "a ceramic resonator" if cksel >> 1 == 0b100 else "a crystal"
    return f"{what}, low power: {lo / 1e6:g} .. {hi / 1e6:g} MHz"


def _problems_m2560(part: mcu.Part, f_cpu_hz: int, fuses: dict) -> list[str]:
    lfuse, hfuse, efuse = fuses["lfuse"], fuses["hfuse"], fuses["efuse"]
    cksel, sut = value(part, fuses, "CKSEL"), value(part, fuses, "SUT")
    mhz = f"{f_cpu_hz / 1e6:g} MHz"
    out = []
    rng = _m2560_crystal_range(cksel)
    if cksel == 0:
        pass                                   # an external clock: the oscillator fuses do not apply
    elif rng is None:
        out.append(f"lfuse 0x{lfuse:02X} selects {clock_source_m2560(cksel)}, not the crystal mcu.f_cpu_hz {mhz} "
                   "needs (CKSEL 0110..0111 or 1010..1111, e.g. lfuse 0xFF)")
    else:
        if not rng[0] <= f_cpu_hz <= rng[1]:
            out.append(f"lfuse 0x{lfuse:02X} selects {clock_source_m2560(cksel)}, not {mhz} (e.g. lfuse 0xFF)")
        if (cksel & 1, sut) not in _CRYSTAL_STARTUP:
            out.append(f"lfuse 0x{lfuse:02X} sets a ceramic resonator's start-up (CKSEL0 {cksel & 1}, SUT {sut:02b}), "
                       "too short for a crystal (CKSEL0 1 with SUT 01, 10 or 11, e.g. lfuse 0xFF)")
    if programmed(part, fuses, "CKDIV8"):
        out.append(f"lfuse 0x{lfuse:02X} programs CKDIV8: the chip would run at {f_cpu_hz / 8e6:g} MHz, not "
                   f"mcu.f_cpu_hz {mhz} (set bit 7, e.g. lfuse 0x{lfuse | 0x80:02X})")
    if not programmed(part, fuses, "SPIEN"):
        out.append(f"hfuse 0x{hfuse:02X} unprograms SPIEN: the chip could no longer be programmed over ISP")
    if value(part, fuses, "BODLEVEL") not in part.bod_levels:
        out.append(f"efuse 0x{efuse:02X} sets BODLEVEL {value(part, fuses, 'BODLEVEL'):03b}, a reserved level "
                   "(111 off, 110 1.8 V, 101 2.7 V, 100 4.3 V; e.g. efuse 0xFC)")
    return out


def _describe_m2560(part: mcu.Part, fuses: dict) -> list[str]:
    lfuse, hfuse, efuse = fuses["lfuse"], fuses["hfuse"], fuses["efuse"]
    cksel, sut = value(part, fuses, "CKSEL"), value(part, fuses, "SUT")
    start = _CRYSTAL_STARTUP.get((cksel & 1, sut)) if _m2560_crystal_range(cksel) else None

    def on(name: str, yes: str = "on", no: str = "off") -> str:
        return yes if programmed(part, fuses, name) else no
    bod = part.bod_levels.get(value(part, fuses, "BODLEVEL"), "reserved")
    return [f"lfuse 0x{lfuse:02X}: {clock_source_m2560(cksel)}" + (f", start-up {start}" if start else "")
            + f"; clock {on('CKDIV8', 'divided by 8 (CKDIV8)', 'not divided')}; "
            f"clock output {on('CKOUT', 'on (CLKO, PE7)')}",
            f"hfuse 0x{hfuse:02X}: EESAVE {on('EESAVE', 'on (a chip erase keeps the EEPROM)')}, "
            f"JTAG {on('JTAGEN')}, OCD {on('OCDEN')}, SPIEN {on('SPIEN')}, "
            f"WDTON {on('WDTON', 'on (the watchdog always runs)')}, boot section {boot_bytes(part, fuses)} B, "
            f"reset {on('BOOTRST', 'into the boot section (the bootloader)', 'at 0x0000')}",
            f"efuse 0x{efuse:02X}: brown-out detection {bod}"]
