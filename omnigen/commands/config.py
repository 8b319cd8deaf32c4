"""`omnigen config`: the robot's settings over the serial link, kept in its EEPROM (docs/bringup.md).

    omnigen config --port P [--robot FILE] [--json]          every setting: the robot's value, the file's
    omnigen config --port P [--robot FILE] KEY=VALUE ...     set them; returns once they are stored
    omnigen config --port P --reset                          back to the firmware's built-in defaults
    omnigen config --port P --save-robot FILE                the robot's values into the robot file
    omnigen config --port P --dump FILE.toml                 a backup: every setting by name
    omnigen config --port P --load FILE.toml                 a backup back into the robot
    omnigen config --port P --diff [FILE]                    what differs from the robot file or a backup

The ids, ranges and conversions are omnigen.twin.settings' for the robot file (`--robot`, default the
paper robot's), which must describe the firmware the robot runs. Every KEY=VALUE is checked before
anything is sent: one bad one changes nothing. The other bring-up commands (calibrate, check,
teleop) open the robot the same way (omnigen.link.bringup, through commands/args.py).
"""
from __future__ import annotations

import difflib
from pathlib import Path

from .. import inputs
from ..model import identity  # robot_edit (tomlkit): imported where it edits or reads keys
from ..twin import settings
from ..gen.codegen import write_targets
from ..errors import ParamError, UserError, toml_error
from ..link.bringup import Robot, apply, change_lines, unit_of
from ..link.session import LinkError
from ..model.robot import load
from .args import add_port_args, check_out_file, connect, print_json, robot_file

FIXED_AT_BUILD = "fixed at build, not a setting"


# ---- KEY=VALUE ---------------------------------------------------------------------------------------
def parse_assignment(text: str, specs) -> tuple[settings.Spec, int]:
    """`KEY=VALUE` -> (its spec, the firmware value), checked against the firmware's range; a
    key that is not a setting says why (fixed at build, or unknown with the closest setting)."""
    from ..model import robot_edit
    key, eq, value = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise UserError(f"{text}: not KEY=VALUE (got {text!r}; expected e.g. modules.FL.trim_us=3.5: "
                        "`omnigen config` with no KEY=VALUE lists the settings and their values)")
    by_key = {sp.setting.key: sp for sp in specs}
    if key not in by_key:
        if robot_edit.schema_key(key) is not None:
            raise UserError(f"{key}: {FIXED_AT_BUILD} (got {text!r}; expected a setting `omnigen config` lists: "
                            "change it in the robot file, regenerate and reflash: omnigen flash)")
        close = difflib.get_close_matches(key, list(by_key), n=1, cutoff=0.6)
        hint = f"did you mean {close[0]}?" if close else "`omnigen config --port P` lists them"
        raise UserError(f"{key}: no such setting (got {text!r}; expected a setting's key: {hint})")
    spec = by_key[key]
    return spec, settings.parse_value(spec, value)


def parse_assignments(texts, specs) -> list[tuple[settings.Spec, int]]:
    out, seen = [], {}
    for text in texts:
        spec, value = parse_assignment(text, specs)
        if spec.setting.key in seen:
            raise UserError(f"{spec.setting.key}: given twice (got {seen[spec.setting.key]!r} and {text!r}; "
                            "expected each setting once)")
        seen[spec.setting.key] = text
        out.append((spec, value))
    return out


# ---- the command ---------------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("config", help="the robot's settings (trims, reversals, gains, limits, IR): list, set, "
                                      "reset, save into the robot file")
    add_port_args(p)
    p.add_argument("assignments", nargs="*", metavar="KEY=VALUE",
                   help="set these settings (robot-file units, e.g. modules.FL.trim_us=3.5), stored in the "
                        "robot's EEPROM (default: only list them)")
    p.add_argument("--reset", action="store_true",
                   help="every setting back to the firmware's built-in defaults (its robot file's), first")
    p.add_argument("--save-robot", metavar="FILE",
                   help="write the robot's values into this robot TOML, keeping its comments and layout, last")
    p.add_argument("--dump", metavar="FILE.toml",
                   help="write every setting's value, by name with the settings format, into FILE.toml (a backup "
                        "`--load` restores; default: none)")
    p.add_argument("--load", metavar="FILE.toml",
                   help="set the settings of a --dump file, all checked before any is sent (default: none)")
    p.add_argument("--diff", nargs="?", const="", default=None, metavar="FILE",
                   help="list only the settings whose value differs from the robot file's (default), or from "
                        "FILE: a --dump backup or another robot file")
    p.add_argument("--json", action="store_true", help="print the settings as JSON (default: a table)")
    p.set_defaults(func=cmd_config)


# ---- backups: --dump / --load / --diff ----------------------------------------------------------------------
DUMP_TABLE = "omnigen_settings"


def dump_text(rb: Robot, values: dict[int, int]) -> str:
    """The backup: a TOML file keyed by setting name, with the settings format and whose robot."""
    from ..model import robot_edit
    v = rb.link.version
    lines = [f"# omnigen config --dump: the settings of robot {v['robot']} on {rb.link.port_name}; restore them "
             "with omnigen config --load FILE", f"[{DUMP_TABLE}]",
             f"settings_format = {settings.SETTINGS_FORMAT}", f'robot = "{v["robot"]}"', f'plan_id = "{v["id"]}"',
             f'firmware = "{v["fw"]}"', "", "[settings]"]
    for spec in rb.specs:
        if spec.available:
            lines.append(f'"{spec.setting.key}" = {_toml(robot_edit.file_value(spec, values[spec.id]))}')
    return "\n".join(lines) + "\n"


def read_dump(path_text: str, option: str) -> dict:
    """A --dump file: {"robot", "settings_format", "settings": {key: value}}, or UserError naming it."""
    import tomllib
    try:
        data = tomllib.loads(inputs.read_text(path_text))
    except FileNotFoundError:
        raise UserError(f"{option}: not found (got {path_text!r}; expected a file `omnigen config --dump` "
                        "wrote)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{option}: cannot read {path_text!r} ({e}; expected a settings backup)") from None
    except ValueError as e:             # TOMLDecodeError, or an integer of too many digits
        raise UserError(f"{option}: {path_text}: not valid TOML (got {toml_error(e)}; expected a file `omnigen config "
                        "--dump` wrote)") from None
    head, values = data.get(DUMP_TABLE), data.get("settings")
    if not isinstance(head, dict) or not isinstance(values, dict):
        raise UserError(f"{option}: {path_text}: not a settings backup (got no [{DUMP_TABLE}] and [settings] "
                        "tables; expected a file `omnigen config --dump` wrote)")
    fmt = head.get("settings_format")
    if fmt != settings.SETTINGS_FORMAT:
        raise UserError(f"{option}: {path_text}: settings format {fmt!r}, this omnigen's is "
                        f"{settings.SETTINGS_FORMAT} (got a backup of other settings; expected one made by "
                        "`omnigen config --dump` of this version, or set the values by hand: omnigen config KEY=VALUE)")
    return {"robot": head.get("robot"), "settings": values}


def dump_changes(dump: dict, path_text: str, specs, robot_name: str) -> list[tuple[settings.Spec, int]]:
    """The backup's values as (spec, firmware value), every one checked, before any is sent."""
    if dump["robot"] != robot_name:
        raise UserError(f"--load: {path_text} is a backup of robot {dump['robot']!r}, the robot is {robot_name!r} "
                        "(got another robot's settings; expected a backup of this one)")
    by_key = {sp.setting.key: sp for sp in specs}
    out = []
    for key, value in dump["settings"].items():
        if key not in by_key:
            raise UserError(f"--load: {path_text}: {key}: no such setting (got {key!r}; expected the settings "
                            "`omnigen config` lists)")
        try:
            out.append((by_key[key], settings.parse_file_value(by_key[key], value)))
        except UserError as e:
            raise UserError(f"--load: {path_text}: {e}") from None
    return out


def diff_reference(path_text: str, robot, specs) -> tuple[str, dict[str, int]]:
    """(what it is, {key: firmware value}) to compare the robot's values with: the robot file's
    (path ""), a --dump backup, or another robot file."""
    if path_text == "":
        return robot.path, {sp.setting.key: sp.default for sp in specs if sp.available}
    text = inputs.read_text(path_text) if Path(path_text).is_file() else ""
    if f"[{DUMP_TABLE}]" in text:
        dump = read_dump(path_text, "--diff")
        by_key = {sp.setting.key: sp for sp in specs}
        out = {}
        for key, value in dump["settings"].items():
            if key in by_key:
                try:
                    out[key] = settings.parse_file_value(by_key[key], value)
                except UserError as e:
                    raise UserError(f"--diff: {path_text}: {e}") from None
        return f"the backup {path_text}", out
    try:
        other = load(path_text)
    except UserError as e:
        raise UserError(f"--diff: {e}") from None
    return path_text, {sp.setting.key: sp.default for sp in settings.specs(other) if sp.available}


def diff_lines(rb: Robot, values: dict[int, int], what: str, ref: dict[str, int]) -> list[str]:
    rows = []
    for spec in rb.specs:
        key = spec.setting.key
        if spec.available and key in ref and ref[key] != values[spec.id]:
            rows.append((key, settings.shown(spec, values[spec.id]) + unit_of(spec),
                         settings.shown(spec, ref[key]) + unit_of(spec)))
    if not rows:
        return [f"the robot's settings equal {what}'s"]
    widths = [max(len(r[i]) for r in rows + [("key", "robot", "")]) for i in range(2)]
    out = [f"{'key':<{widths[0]}}  {'robot':<{widths[1]}}  {what}"]
    out += [f"{k:<{widths[0]}}  {a:<{widths[1]}}  {b}" for k, a, b in rows]
    out.append(f"{len(rows)} setting{'s' if len(rows) != 1 else ''} differ{'s' if len(rows) == 1 else ''}")
    return out


def _check_dump_target(path_text: str) -> None:
    """--dump FILE: a new file, or an earlier backup it refreshes; never another file (`--dump` onto
    the --robot or --save-robot file replaced the robot file with a backup, exit 0)."""
    path = Path(path_text)
    if not path.is_file():
        return
    try:
        text = inputs.read_text(path)
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"--dump: {path_text} exists and cannot be read (got {e}; expected a new file or an "
                        "earlier --dump backup to replace)") from None
    if f"[{DUMP_TABLE}]" not in text:
        what = "a robot file" if "[geometry]" in text else "not a settings backup"
        raise UserError(f"--dump: {path_text} exists and is {what} (got no [{DUMP_TABLE}] in it; expected a new "
                        "file or an earlier --dump backup to replace: a backup never overwrites another file)")


def _check_save_target(path_text: str):
    """--save-robot FILE: an existing, readable robot file (checked before the port opens)."""
    path = Path(path_text)
    if not path.is_file():
        raise UserError(f"--save-robot: not a file (got {path_text!r}; expected the robot TOML to update, e.g. "
                        "the --robot file)")
    mode = path.stat().st_mode
    if not mode & 0o222:
        # the file is replaced by a rename, which its own write bits do not stop: its owner's
        # chmod a-w (a robot file kept as shipped) is obeyed here, root's too
        raise UserError(f"--save-robot: read-only (got {path_text!r}, mode {mode & 0o777:o}; expected a robot TOML "
                        f"that may change: chmod u+w {path_text}, or save into a copy of it)")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise UserError(f"--save-robot: cannot read {path_text!r} (got {e.strerror}; expected a readable robot "
                        "TOML)") from None
    try:
        return load(path_text), text
    except UserError as e:
        raise UserError(f"--save-robot: {e}") from None


def _listing(rb: Robot, values: dict[int, int], st: dict) -> list[str]:
    rows = [("key", "robot", Path(rb.file).name, "accepted")]
    marks = []
    for spec in rb.specs:
        if not spec.available:
            continue
        v = values[spec.id]
        rows.append((spec.setting.key, settings.shown(spec, v) + unit_of(spec),
                     settings.shown(spec, spec.default) + unit_of(spec), settings.describe_range(spec)))
        marks.append("*" if v != spec.default else " ")
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    where = {"ee": "stored in its EEPROM", "def": "the built-in defaults, nothing stored",
             "old": "the built-in defaults (the EEPROM holds another firmware's settings, ignored)",
             "wr": "being written"}[st["stg"]]
    v = rb.link.version
    out = [f"robot {v['robot']} (firmware {v['fw']}) on {rb.link.port_name}: settings {where} (stg={st['stg']})"]
    for i, r in enumerate(rows):
        mark = "" if i == 0 else marks[i - 1]
        out.append(f"{mark or ' '} {r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}".rstrip())
    if any(m == "*" for m in marks):
        out.append(f"* the robot's value differs from {rb.file}'s (save it there: omnigen config --save-robot "
                   f"{rb.file})")
    return out


def _json(rb: Robot, values: dict[int, int], st: dict) -> dict:
    from ..model import robot_edit
    rows = []
    for spec in rb.specs:
        if not spec.available:
            continue
        rows.append({"id": spec.id, "key": spec.setting.key, "unit": spec.setting.unit,
                     "robot": robot_edit.file_value(spec, values[spec.id]),
                     "file": robot_edit.file_value(spec, spec.default),
                     "robot_fw": values[spec.id], "fw_unit": spec.setting.fw_unit,
                     "fw_range": [spec.lo, spec.hi], "accepted": settings.describe_range(spec)})
    return {"robot": rb.link.version["robot"], "file": rb.file, "stg": st["stg"], "settings": rows}


def cmd_config(args) -> int:
    from ..model import robot_edit
    robot, path = robot_file(args)
    # Input to check against the ranges is checked before the port opens (nothing is sent before
    # all of it is good); with none, the ranges are worked out once the port is open.
    checks = bool(args.assignments or args.load or args.diff is not None)
    specs = settings.specs(robot) if checks else None
    changes = parse_assignments(args.assignments, specs) if checks else []
    if args.load and (changes or args.reset):
        raise UserError(f"--load: not with {'--reset' if args.reset else 'KEY=VALUE'} (got both; expected the "
                        "backup alone: it sets every setting it holds)")
    if args.load:           # checked before the port opens: a bad backup sends nothing
        changes = dump_changes(read_dump(args.load, "--load"), args.load, specs, robot.name)
    if args.dump:
        check_out_file(args, "dump", ".toml")
        _check_dump_target(args.dump)
    ref = diff_reference(args.diff, robot, specs) if args.diff is not None else None
    save = _check_save_target(args.save_robot) if args.save_robot else None
    if save is not None and (identity.plan_id(save[0]), save[0].name) != (identity.plan_id(robot), robot.name):
        raise UserError(f"--save-robot: {args.save_robot} describes {save[0].name!r} (plan id "
                        f"{identity.plan_id(save[0])}), --robot {path} {robot.name!r} (plan id "
                        f"{identity.plan_id(robot)}) (expected the robot file the firmware was built from, or a "
                        "copy of it)")
    out: list[str] = []
    with connect(args, robot, path, specs) as rb:
        if args.reset:
            rb.link.reset_settings()
            st = rb.link.wait_settings_stored()
            if st["stg"] != "ee":
                raise LinkError(f"{rb.link.where}: after `defaults` the robot reports stg={st['stg']} (expected ee)")
            out.append(f"every setting back to the firmware's built-in defaults ({path}'s when it was built); stored")
        values = rb.values()
        if args.load:
            out.append(f"loading {args.load} ({len(changes)} settings)")
        if changes:
            done = apply(rb, changes, values)
            out += change_lines(done)
            values = rb.values()
            if any(old != new for _, old, new in done):
                out.append("stored in the robot's EEPROM (stg=ee)")
        st = rb.link.status()
        if save is not None:
            save_path = args.save_robot
            try:
                text, written = robot_edit.save_settings(save[1], save_path, values)
            except UserError as e:
                raise UserError(f"--save-robot: {e}") from None
            if written:
                try:
                    write_targets({Path(save_path): text})
                except ParamError as e:
                    raise UserError(f"--save-robot: {e.message}") from None
                out.append(f"saved into {save_path}: " + ", ".join(f"{k} = {_toml(v)}" for k, v in written.items()))
                planned = [k for k in written if k in ("drive.max_speed_mm_s", "drive.accel_mm_s2")]
                if planned:
                    out.append(f"note: {', '.join(planned)} are part of the plan id: schedules planned with "
                               f"{save_path} now need the firmware built from it (omnigen flash --robot {save_path})")
            else:
                out.append(f"{save_path} already holds the robot's values: unchanged")
        if args.dump:
            write_targets({Path(args.dump): dump_text(rb, values)})
            out.append(f"dumped {sum(sp.available for sp in rb.specs)} settings into {args.dump} (settings format "
                       f"{settings.SETTINGS_FORMAT}; restore: omnigen config --load {args.dump})")
        if ref is not None:
            if args.json:
                doc = _json(rb, values, st)
                doc["differences"] = [r for r in doc["settings"]
                                      if r["key"] in ref[1] and ref[1][r["key"]] != r["robot_fw"]]
                doc["against"] = ref[0]
                print_json(doc)
                return 0
            out += diff_lines(rb, values, *ref)
        if args.json:
            print_json(_json(rb, values, st))
            return 0
        if not out:
            out = _listing(rb, values, st)
    print("\n".join(out))
    return 0


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return f"{value:g}" if isinstance(value, float) else str(value)
