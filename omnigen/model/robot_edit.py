"""Settings written back into a robot file as a person wrote it: tomlkit keeps the comments, the
order and the layout; only the values that differ from the file's change, a key the file leaves
out is added to its table, a table the file lacks is created (`omnigen config --save-robot`).

The result is checked before anyone writes it: it must load as a robot (omnigen.model.robot) whose
settings are exactly the values saved.
"""
from __future__ import annotations

import tomlkit

from . import robot as robot_mod
from ..twin import settings
from ..errors import UserError


schema_key = robot_mod.schema_key       # (config.py looks keys up here)


def file_value(spec: settings.Spec, fw: int):
    """A firmware value as the robot file's key holds it (its TOML type: 3.5, true, 500, "resume")."""
    key = schema_key(spec.setting.key)
    text = settings.shown(spec, fw)
    if key.type is bool:
        return text == "true"
    if key.type is str:
        return text
    if key.type is int:
        return int(round(float(text)))
    return float(text)


def changes(file_robot, values: dict[int, int]) -> dict[str, object]:
    """{key: TOML value} for every setting whose value (by id, firmware units) differs from what
    the file says (its default when it leaves the key out). [battery] keys only when the file
    has [battery]."""
    out = {}
    for spec in settings.specs(file_robot):
        if spec.available and spec.id in values and values[spec.id] is not None and values[spec.id] != spec.default:
            out[spec.setting.key] = file_value(spec, values[spec.id])
    return out


def with_values(text: str, path: str, new: dict[str, object]) -> str:
    """The robot file's text with these keys set; everything else as it was."""
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.TOMLKitError as e:
        raise UserError(f"{path}: (file): not valid TOML (got {e}; expected TOML as in docs/robot.md)") from None
    for key, value in new.items():
        *tables, name = key.split(".")
        node = doc
        for i, part in enumerate(tables):
            if part not in node:
                # [modules.FL] alone, not an empty [modules] above it
                node[part] = tomlkit.table(is_super_table=i < len(tables) - 1)
            node = node[part]
        old = node.item(name) if name in node else None
        node[name] = value
        if old is not None and old.trivia.comment:      # the comment stays in its column
            item = node.item(name)
            width = len(old.trivia.comment_ws) + len(old.as_string()) - len(item.as_string())
            item.trivia.comment_ws = " " * max(1, width)
    return tomlkit.dumps(doc)


def save_settings(text: str, path: str, values: dict[int, int]) -> tuple[str, dict[str, object]]:
    """(new text, {key: value written}) for the robot file at `path` holding `text`, so that it
    says the firmware values `values` (by setting id). The new text is loaded back and must give
    exactly these values; UserError otherwise (nothing is written by this function)."""
    file_robot = robot_mod.parse(text, path)
    new = changes(file_robot, values)
    if not new:
        return text, {}
    out = with_values(text, path, new)
    saved = robot_mod.parse(out, path)
    for spec in settings.specs(saved):
        if spec.setting.key in new and spec.default != values[spec.id]:
            raise UserError(f"{path}: {spec.setting.key}: would read back as {settings.shown(spec, spec.default)}, "
                            f"not the robot's {settings.shown(spec, values[spec.id])} (expected a value the file "
                            "can hold exactly; nothing written)")
    return out, new
