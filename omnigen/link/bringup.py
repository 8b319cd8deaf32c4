"""The robot the bring-up commands (config, calibrate, check, teleop) talk to: an open link
checked to run firmware built from a robot file, that file's settings table, settings written
as one stored change, the robot held straight, and the lines that show a status or a change.

The values come in as the commands' options gave them (`--port`, `--baud`, `--timeout-s`,
`--robot`), and the errors name those options: these functions exist for the commands.
numpy comes with the robot model: `robot_file` imports it when called, not this module.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import UserError
from ..model.chassis import MODULES
from ..resources import default_robot
from .session import Link, LinkError, check_identity, open_link, shown


@dataclass
class Robot:
    """An open link to a robot whose firmware was built from `robot` (its file), and the
    settings table of that file."""
    link: Link
    robot: object
    file: str
    specs: tuple

    @property
    def by_key(self) -> dict:
        return {sp.setting.key: sp for sp in self.specs}

    def spec(self, key: str):
        return self.by_key[key]

    def values(self) -> dict[int, int]:
        """The value in force of every setting the firmware has, by id."""
        got = self.link.settings(self.specs)
        missing = [self.specs[i].setting.key for i, v in got.items() if v is None]
        if missing:
            raise LinkError(f"{self.link.where}: the robot's firmware has no {missing[0]} (error 26), which "
                            f"--robot {self.file} has: it was built from another robot file (pass that one "
                            "as --robot, or flash the firmware of this one: omnigen flash)")
        return got

    def get(self, key: str) -> int:
        v = self.link.get_setting(self.spec(key))
        if v is None:
            raise LinkError(f"{key}: the robot's firmware has no such setting (error 26: fixed at build; "
                            "regenerate and reflash: omnigen flash)")
        return v

    def close(self) -> None:
        self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.link.__exit__(*exc)        # an error on the way out stops the motors (Link)


def robot_file(robot_arg: str | None):
    """(the robot, its path as shown) of --robot, else the paper robot's (relative to the working
    directory when it is below it)."""
    from ..model.robot import load
    if robot_arg:
        return load(robot_arg), robot_arg
    path = default_robot()
    try:
        shown = str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        shown = str(path)
    return load(path), shown


def connect(port, baud: int | None, timeout_s: float, robot, path: str, robot_given: bool,
            specs=None) -> Robot:
    """The link to the robot, checked to run firmware built for the robot file (an error
    otherwise: the settings' ids and ranges would not be its). `baud` None: the file's."""
    from ..twin import settings
    baud = baud if baud is not None else robot.mcu.baud
    link = open_link(port, baud, timeout_s, robot)
    why = check_identity(link.version, robot)
    if why:
        link.close()
        given = "" if robot_given else " (the default)"
        raise UserError(f"--robot {path}{given}: {why} (pass the robot file the firmware was built from as "
                        f"--robot FILE, or flash this one's: omnigen flash --robot {path})")
    if int(link.version.get("set", -1)) != settings.SETTINGS_FORMAT:
        link.close()
        raise UserError(f"{link.where}: the firmware's settings are format {link.version.get('set')}, this omnigen's "
                        f"{settings.SETTINGS_FORMAT} (flash the firmware built by this omnigen: omnigen flash)")
    # The ranges (root finding: scipy.optimize, half a second to import) are worked out once
    # the port is open and the firmware known, so the robot sees the command line at once.
    try:
        specs = settings.specs(robot) if specs is None else specs
    except BaseException:
        link.close()
        raise
    return Robot(link, robot, path, specs)


def apply(rb: Robot, changes, before: dict[int, int] | None = None) -> list[tuple[object, int, int]]:
    """Stage each (spec, value) the robot does not already have and commit them together (one
    EEPROM write: after a reset or power loss all are old or all new), then wait until it has
    stored them (stg=ee). Returns (spec, old, new) for every one given."""
    before = before if before is not None else {sp.id: rb.get(sp.setting.key) for sp, _ in changes}
    done = [(spec, before[spec.id], value) for spec, value in changes]
    changed = [(spec, value) for spec, old, value in done if old != value]
    if changed:
        rb.link.commit_settings(changed)
    if any(old != new for _, old, new in done):
        st = rb.link.wait_settings_stored()
        if st["stg"] != "ee":
            raise LinkError(f"{rb.link.where}: after the change the robot reports stg={st['stg']} (expected ee: "
                            "stored in EEPROM)")
    return done


def hold_straight(link) -> dict:
    """A run or drive in progress is stopped; the servos are commanded straight ahead (`drive
    inf 0`: the robot goes idle at the deadman with them straight, as after a reset)."""
    st = link.status()
    if st["mode"] not in ("idle", "done"):
        link.stop()
    link.command("drive inf 0")
    return link.status()


# ---- lines for people ---------------------------------------------------------------------------------
def unit_of(spec) -> str:
    return f" {spec.setting.unit}" if spec.setting.unit else ""


def change_lines(done) -> list[str]:
    """One line per (spec, old, new) of `apply`: the key, old -> new, or unchanged."""
    from ..twin import settings
    width = max((len(sp.setting.key) for sp, _, _ in done), default=0)
    out = []
    for spec, old, new in done:
        if old == new:
            out.append(f"{spec.setting.key:<{width}}  {settings.shown(spec, new)}{unit_of(spec)} (unchanged)")
        else:
            out.append(f"{spec.setting.key:<{width}}  {settings.shown(spec, old)} -> "
                       f"{settings.shown(spec, new)}{unit_of(spec)}")
    return out


def format_status(st: dict, version: dict | None = None) -> list[str]:
    """A status reply's named fields, one per line."""
    k = st["k"]
    steering = (f"crab {st['phi'] / 100:.2f}°" if st["phi"] else
                "straight" if k == 0 else f"R = {2**32 / k:.0f} mm ({k / 2**32 * 1000:.4f} /m)")
    ir = " ".join(f"{m}{'*' if b == '1' else '-'}" for m, b in zip(MODULES, st["ir"]))
    out = []
    if version:
        out.append(f"robot       {version['robot']} (firmware {version['fw']}, plan id {version['id']}, "
                   f"schedule format {version['sched']}, robot file {version['sha']})")
    out += [f"mode        {st['mode']}",
            f"position    {st['s']:.1f} mm along the schedule",
            f"steering    {steering}",
            f"speed       {st['v']} mm/s",
            f"ir          {ir}" + ("  (obstacle: motors held off)" if st["obst"] else ""),
            f"schedule    {st['src']} (check {st['sst']}, image CRC {st['scrc']:04X}); upload {st['up']}"
            + (f", {st['upn']} bytes" if st["up"] != "idle" else "")
            + ("; EEPROM of an older firmware: ignored" if st["ee"] == "old" else ""),
            f"errors      bad lines {st['bad']}, refused {st['ref']}, bytes lost {st['ovr']}, "
            f"late frames {st['late']}",
            f"since reset {st['t']} ticks ({st['t'] / 50:.1f} s), reset cause {st['rst']}"]
    return out


# ---- the sensors, as the version line reports them (docs/sensors.md) ---------------------------------
IMU_READY, IMU_FAULT, IMU_BAD_ID = 1, 2, 4        # firmware/imu.h's flags
WHO_AM_I = 0x68
GYRO_RETRY_S = 1.0               # imu.c: a failed bring-up is retried after 50 ticks
GYRO_BIAS_READS = 512            # core/gyro.h: the good reads at rest after boot the bias takes


@dataclass(frozen=True)
class Gyro:
    """The version line's ` imu=` field of a build with [imu], and the robot file's scale."""
    who: int
    flags: int
    raw: int                  # the last good sample of the yaw axis, LSB
    reads_ok: int             # saturates at 65535
    reads_failed: int
    bus_resets: int
    bias_ready: bool
    bias_q8: int              # LSB/256
    heading: int              # LSB·tick/256, scaled by imu.gyro_scale_ppm, as int32
    lsb_per_deg_s: float

    @property
    def ready(self) -> bool:
        return bool(self.flags & IMU_READY)

    def deg_s(self, lsb: float) -> float:
        return lsb / self.lsb_per_deg_s

    @property
    def bias_deg_s(self) -> float:
        return self.bias_q8 / 256 / self.lsb_per_deg_s

    @property
    def rate_deg_s(self) -> float:
        """The last sample less the bias: the robot's turn rate about the gyro's axis."""
        return (self.raw - self.bias_q8 / 256) / self.lsb_per_deg_s

    def heading_deg(self, heading: int | None = None) -> float:
        from ..target import TICK_HZ
        return (self.heading if heading is None else heading) / 256 / TICK_HZ / self.lsb_per_deg_s

    def turned_deg(self, since: "Gyro") -> float:
        """The heading's change from `since` (the 32-bit sum's wrap taken out)."""
        d = (self.heading - since.heading) & 0xFFFFFFFF
        return self.heading_deg(d - (1 << 32) if d & 0x80000000 else d)

    def fault(self, robot) -> str | None:
        """Why the gyro is not working, in words a person acts on; None when it is."""
        if self.ready:
            return None
        sda, scl = _twi_pins(robot)
        addr = f"imu.address = 0x{robot.imu.address:02x}"
        if self.bus_resets:
            return (f"the TWI bus is stuck ({self.bus_resets} bus resets: SDA or SCL held low): check the gyro's "
                    f"SDA to {sda} and SCL to {scl}, their pull-ups and the gyro's 3.3 V supply (docs/wiring.md)")
        if self.flags & IMU_BAD_ID:
            return (f"the device at {addr} answers WHO_AM_I 0x{self.who:02x}, not the MPU-6050's 0x{WHO_AM_I:02x}: "
                    "another part answers there (set imu.address to the gyro's, or replace the part)")
        return (f"no gyro answers at {addr} (absent): check its 3.3 V supply, SDA to {sda}, SCL to {scl} and its "
                "AD0 pin (low: 0x68, high: 0x69)")


def _twi_pins(robot) -> tuple[str, str]:
    """(SDA, SCL) of the robot's part."""
    pins = {signal: pin for pin, signal in robot.sensor_pins().items()}
    return pins["imu SDA"], pins["imu SCL"]


def version_now(link) -> dict:
    """A fresh version line's fields (the sensors' state is on it)."""
    r = link.command("version")
    from .protocol import parse_fields
    for line in r.lines:
        if line.startswith("version "):
            try:
                return parse_fields(line, "version")
            except ValueError as e:
                raise LinkError(f"{link.where}: `version`: a garbled answer ({e})") from None
    got = ", ".join(map(shown, r.lines[-3:])) or "only ok"
    raise LinkError(f"{link.where}: `version`: no version line in the answer (got {got}; expected `version fw=...`)")


def gyro(rb: Robot) -> Gyro:
    """The gyro's state now (an error if the robot file or the firmware has none)."""
    if rb.robot.imu is None:
        raise UserError(f"--robot {rb.file}: no [imu] table: the robot has no gyro (add [imu], regenerate and "
                        "reflash: omnigen flash)")
    return _gyro_of(rb, version_now(rb.link))


def _cut_short(rb: Robot, v: dict, field: str) -> LinkError:
    """The firmware cut its version line before `field` (too long a robot name for its counters)."""
    return LinkError(f"{rb.link.where}: the firmware cut its version line (cut=1, longer than its line buffer) "
                     f"before its {field}= field: robot name {v.get('robot', '?')!r} ({len(v.get('robot', ''))} "
                     f"characters) with large counters; a name of at most 24 characters keeps the line whole "
                     f"(change `name` in {rb.file}, regenerate and reflash: omnigen flash)")


def _gyro_of(rb: Robot, v: dict) -> Gyro:
    if "imu" not in v and "cut" in v:
        raise _cut_short(rb, v, "imu")
    if "imu" not in v:
        raise LinkError(f"{rb.link.where}: the firmware reports no gyro (no imu= on its version line), which "
                        f"--robot {rb.file} has: flash the firmware built from it (omnigen flash)")
    who, flags, *n = v["imu"]          # nine numbers: the version line's parser checks the count
    return Gyro(who, flags, n[0], n[1], n[2], n[3], bool(n[4]), n[5], n[6], rb.robot.imu.lsb_per_deg_s)


def sensors(rb: Robot) -> tuple[Gyro, tuple[int, int]]:
    """The gyro's state and the (left, right) encoder counts, from one version line: the same
    instant for both (a robot with [imu] and [encoders])."""
    if rb.robot.imu is None or rb.robot.encoders is None:
        raise UserError(f"--robot {rb.file}: no [{'imu' if rb.robot.imu is None else 'encoders'}] table: the "
                        "robot needs a gyro and wheel encoders for this")
    v = version_now(rb.link)
    return _gyro_of(rb, v), _enc_of(rb, v)


def encoder_counts(rb: Robot) -> tuple[int, int]:
    """The (left, right) encoder counts now."""
    if rb.robot.encoders is None:
        raise UserError(f"--robot {rb.file}: no [encoders] table: the robot has no wheel encoders")
    return _enc_of(rb, version_now(rb.link))


def _enc_of(rb: Robot, v: dict) -> tuple[int, int]:
    if "enc" not in v and "cut" in v:
        raise _cut_short(rb, v, "enc")
    if "enc" not in v:
        raise LinkError(f"{rb.link.where}: the firmware reports no encoders (no enc= on its version line), which "
                        f"--robot {rb.file} has: flash the firmware built from it (omnigen flash)")
    left, right = v["enc"]
    return left, right
