"""The control tick under every kind of load (docs/benchmark.md, "The tick's cases"): the shipped
firmware run in simavr through scripted cases, each tick timed on the probe pin, and the
interrupt handlers that fall inside a timed tick taken out of it (the harness traces every
handler: `--isr-trace`).

Cases: the built-in spiral; a stored schedule with cusps and a crab (a crab lane change); the
same as a compact image (a REPEAT record, format 3); a live
`drive` with telemetry every tick (more than the line carries); a `drive` while a schedule is
uploaded and saved; settings changed during a `drive`; battery compensation on (a robot with
[battery], its voltage sagging on the ADC pin). A tick's own work is its probe window less the
handlers inside it; the interrupt load of a frame is the handlers' cycles between two frame
starts.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..gen import board
from ..run import harness
from ..link import session as link, protocol
from ..plan import schedule
from ..plan.compiled import compiled
from ..twin import sched, store
from ..plan.cover_schedule import _encode_image, crab_lane_change, legs_schedule_for
from ..errors import UserError
from ..target import F_CPU_HZ, TICK_HZ

RUN_AT_S = 0.31              # `run` after the stored image's check (a fraction of a second)
DRIVE_EVERY_S = 0.4          # inside the deadman
CHUNK_EVERY_S = 0.07         # an upload chunk: 16 bytes, 54 ms of EEPROM writes in simavr
FINAL_STATUS_BEFORE_END_S = 0.1  # measure's `?`, which checks what the case did


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    time_s: float
    uart: tuple                              # (t_s, bytes)
    eeprom: bytes | None = None
    adc: tuple = ()                          # (t_s, channel, mV)
    from_s: float = 0.0                      # ticks timed from here ...
    to_s: float | None = None                # ... to here (default: the end)
    expect: tuple = ()                       # status fields the final `?` must show: (key, value)
    bat_mv: tuple | None = None              # ... and the battery voltage it must report: (lo, hi)


@dataclass
class CaseResult:
    name: str
    description: str
    own_cycles: np.ndarray = field(repr=False)     # per timed tick, interrupts taken out
    with_isr_cycles: np.ndarray = field(repr=False)
    isr_in_ticks: int                              # handler runs inside timed ticks
    isr_frame_max_cycles: int                      # the worst frame's interrupt load
    isr_frame_max_share: float                     # ... of the 20 ms frame
    isr_cycles_by_vector: dict = field(default_factory=dict, repr=False)   # vector -> each run's cycles

    def report(self) -> dict:
        c = self.own_cycles
        return {"description": self.description, "ticks": int(c.size), "min": int(c.min()),
                "mean": round(float(c.mean()), 1), "p99": int(np.percentile(c, 99, method="higher")),
                "max": int(c.max()), "max_with_isr": int(self.with_isr_cycles.max()),
                "isr_in_ticks": self.isr_in_ticks, "isr_frame_max_cycles": self.isr_frame_max_cycles,
                "isr_frame_max_pct": round(100 * self.isr_frame_max_share, 3)}


def _drives(t0: float, t1: float, lines) -> list:
    """`drive` lines from t0 to t1 every DRIVE_EVERY_S, cycling through `lines`."""
    out, k = [], 0
    t = t0
    while t < t1:
        out.append((t, lines[k % len(lines)]))
        t += DRIVE_EVERY_S
        k += 1
    return out


def cases(robot, battery_robot=None) -> list[Case]:
    """The cases for `robot` (the paper robot's firmware); `battery_robot`: the same with
    [battery], for the battery case (its own firmware)."""
    default = schedule.schedule_for(robot, schedule.default_path(robot))
    settle = compiled(robot).config.settle_ticks
    spiral_s = RUN_AT_S + (settle + default.replay.ticks + 20) / TICK_HZ
    lane = legs_schedule_for(robot, crab_lane_change(robot, 300.0, 1300.0), name="crab lane change")
    lane_s = RUN_AT_S + (lane.replay.ticks + 40 * settle) / TICK_HZ
    # a compact image: the lane change as a period (ending at a cusp) and a REPEAT of 3 more
    # passes, so the executor resolves the REPEAT at a segment's end in the tick
    period = list(lane.image_records)
    last = period[-1]
    period[-1] = sched.Segment(last.length_u, last.step_q12, last.a, last.b, last.kind, last.reverse, last.coarse,
                               True, settle)
    rows = _encode_image(robot, period + [sched.repeat(len(period), 3)], 0)
    rows_s = RUN_AT_S + 4 * (lane.replay.ticks + 40 * settle) / TICK_HZ
    turns = [b"drive 500 100\n", b"drive -400 100\n", b"drive 800 120\n", b"drive inf 120\n",
             b"crab 1500 80\n", b"crab -2000 80\n", b"drive 350 100\n"]
    upload = default.image                                  # the spiral's image, uploaded
    chunks = [link.load_line(upload)] + [link.data_line(off, upload[off:off + link.protocol.DATA_MAX_BYTES])
                                         for off in range(0, len(upload), link.protocol.DATA_MAX_BYTES)]
    upload_end = 0.5 + len(chunks) * CHUNK_EVERY_S + 1.0
    settings = []
    for k in range(35):                 # the last at 3.75 s: written by the final `?`
        t = 0.3 + 0.1 * k
        settings.append((t, b"set %d %d\n" % (k % 4, (k * 317) % 12000 - 6000)))       # trims
        if k % 3 == 0:
            settings.append((t + 0.05, b"set %d %d\n" % (12 + k % 2, 15000 + 37 * k)))  # gains
    out = [
        # timed up to the final `?` (measure's check): its status line's transmit interrupts are
        # not the run's, and where they fall among the idle ticks after it is the build's luck
        Case("spiral", "the built-in spiral, `run` to its end", spiral_s, ((RUN_AT_S, b"run\n"),),
             from_s=RUN_AT_S + 0.02, to_s=spiral_s - FINAL_STATUS_BEFORE_END_S,
             expect=(("mode", "done"), ("src", "builtin"))),
        Case("cusps_crab", "a stored schedule with cusps and a crab: the crab lane change", lane_s,
             ((RUN_AT_S, b"run\n"),), eeprom=store.eeprom_image(lane.image), from_s=RUN_AT_S + 0.02,
             expect=(("mode", "done"), ("src", "stored"))),
        Case("compact_rows", "a stored compact schedule: the lane change and a REPEAT of it (format 3)", rows_s,
             ((RUN_AT_S, b"run\n"),), eeprom=store.eeprom_image(rows), from_s=RUN_AT_S + 0.02,
             expect=(("mode", "done"), ("src", "stored"))),
        Case("drive_telemetry", "`drive` and `crab` with telemetry every tick (more than the line carries)",
             6.0, ((0.05, b"telemetry 20\n"), *_drives(0.1, 6.0, turns)), from_s=0.2),
        Case("drive_upload", "`drive` while a schedule is uploaded and saved", upload_end + 0.5,
             (*_drives(0.1, upload_end + 0.5, turns[:3]),
              *((0.5 + k * CHUNK_EVERY_S, (line + "\n").encode()) for k, line in enumerate(chunks))),
             from_s=0.2, expect=(("up", "done"), ("src", "stored"), ("sst", "ok"))),
        Case("settings_change", "settings (trims, gains) changed during a `drive`", 4.6,
             (*_drives(0.1, 4.6, turns[:2]), *settings), from_s=0.2, expect=(("stg", "ee"),)),
    ]
    if battery_robot is not None:
        ch = battery_robot.battery.adc_channel
        div = battery_robot.battery.divider
        sag = [(0.0, ch, round(12600 / div))] + [(0.5 + 0.1 * k, ch, round((12600 - 50 * k) / div)) for k in range(40)]
        out.append(Case("battery", "battery compensation on, the pack sagging 12.6 -> 10.6 V during a `drive`",
                        5.0, tuple(_drives(0.1, 5.0, turns[:3])), adc=tuple(sag), from_s=0.3,
                        expect=(("mode", "drive"),), bat_mv=(10400, 10800)))
    return out


def measure(case: Case, elf: Path, robot, calibration_cycles: int, build_dir: Path | str = "build",
            extra: tuple[str, ...] = ()) -> CaseResult:
    """Run the case; every tick from case.from_s on timed, interrupts inside it taken out; a final
    `?` must show case.expect (the case did what it says). `extra`: more harness options (the
    sensors' inputs)."""
    pin = board.probe_pin(robot)["pin"]
    uart = [*case.uart, (case.time_s - FINAL_STATUS_BEFORE_END_S, b"?\n")]
    with _eeprom_file(case, build_dir) as eeprom:
        kwargs = {"adc": list(case.adc)} if case.adc else {}
        tr = harness.run(elf, case.time_s, robot=robot, uart=uart, eeprom=eeprom, probe=[pin],
                         build_dir=build_dir, isr=True, extra=extra, **kwargs)
    last = [line for _, line in tr.uart_tx if line.startswith("status")]
    got = protocol.parse_status(last[-1]) if last else {}
    wrong = [(k, v, got.get(k)) for k, v in case.expect if got.get(k) != v]
    if case.bat_mv and not case.bat_mv[0] <= got.get("bat", 0) <= case.bat_mv[1]:
        wrong.append(("bat", case.bat_mv, got.get("bat")))
    if not last or wrong:
        raise UserError(f"{elf}: the {case.name} case did not do what it says (got {wrong or 'no status'}; "
                        f"expected {dict(case.expect)} at its end)")
    if tr.resets:
        raise UserError(f"{elf}: the {case.name} case reset the firmware ({tr.resets[0][1]} at "
                        f"{tr.resets[0][0] / F_CPU_HZ:.3f} s; expected none)")
    edges = sorted((t, lv) for t, p, lv in tr.probe if p == pin)
    t = np.array([c for c, _ in edges], dtype=np.int64)
    rises, falls = t[0::2], t[1::2]
    n = min(rises.size, falls.size)
    rises, falls = rises[:n], falls[:n]
    lo = case.from_s * F_CPU_HZ
    hi = (case.to_s if case.to_s is not None else case.time_s) * F_CPU_HZ
    sel = (rises >= lo) & (falls <= hi)
    rises, falls = rises[sel], falls[sel]
    if rises.size < 10:
        raise UserError(f"{elf}: the {case.name} case timed {rises.size} ticks (expected a run of them)")
    isr = np.array([(s, e) for s, e, _ in tr.isr], dtype=np.int64).reshape(-1, 2)
    overlap = np.zeros(rises.size, dtype=np.int64)
    inside = 0
    for s, e in isr:
        k = np.searchsorted(rises, e, side="left") - 1          # the last window starting before e
        if 0 <= k < rises.size and s < falls[k]:
            cut = min(e, falls[k]) - max(s, rises[k])
            if cut > 0:
                overlap[k] += cut
                inside += 1
    widths = falls - rises - calibration_cycles
    frames = tr.servo[0][0]                                      # frame starts: servo FL's rises
    frames = frames[(frames >= lo) & (frames <= hi)]
    load = np.zeros(max(frames.size - 1, 1), dtype=np.int64)
    if frames.size > 1 and isr.size:
        which = np.searchsorted(frames, isr[:, 0], side="right") - 1
        ok = (which >= 0) & (which < frames.size - 1)
        np.add.at(load, which[ok], (isr[:, 1] - isr[:, 0])[ok])
    frame_cycles = F_CPU_HZ // TICK_HZ
    by_vector: dict = {}
    for s, e, v in tr.isr:
        if lo <= s <= hi:
            by_vector.setdefault(v, []).append(e - s)
    return CaseResult(case.name, case.description, widths - overlap, widths, inside, int(load.max()),
                      float(load.max()) / frame_cycles, by_vector)


class _eeprom_file:
    """A temporary EEPROM image file for a case that starts from one (else None)."""

    def __init__(self, case: Case, build_dir):
        self.case, self.path = case, None
        self.dir = Path(build_dir) / "tickcases"

    def __enter__(self):
        if self.case.eeprom is None:
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / f"{self.case.name}.eeprom"
        self.path.write_bytes(self.case.eeprom)
        return self.path

    def __exit__(self, *exc):
        if self.path is not None:
            self.path.unlink(missing_ok=True)
