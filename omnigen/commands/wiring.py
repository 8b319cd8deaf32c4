"""`omnigen wiring`: the robot file's pins as the firmware drives them, one signal a line.

    omnigen wiring [--robot FILE] [--json]

Each pin is shown as the port pin it resolves to (PB5), with the board's header name beside it
where the part comes on a known board (the Arduino Mega 2560's D11), and the peripheral that
drives it (OC1A, GPIO, USART0, TWI, INTn). docs/wiring.md.
"""
from __future__ import annotations

from ..gen.wiring import rows
from .args import add_robot_arg, load_robot, print_json


def register(sub) -> None:
    p = sub.add_parser("wiring", help="the robot's pins: port pin, board header name, peripheral")
    add_robot_arg(p)
    p.add_argument("--json", action="store_true", help="print the rows as JSON (default: a table)")
    p.set_defaults(func=run)


def run(args) -> int:
    from .. import mcu
    from ..model.boards import board_for
    robot = load_robot(args)
    table = rows(robot)
    part = mcu.part_of(robot)
    board = board_for(part.name)
    if args.json:
        print_json({"robot": robot.name, "part": part.name, "board": board.title if board else None, "pins": table})
        return 0
    on = f" on an {board.title}" if board else ""
    print(f"robot {robot.name} ({robot.path}): {part.title}{on}")
    cols = ["signal", "pin", "header", "drives"] if board else ["signal", "pin", "drives"]
    width = {c: max(len(c), *(len(r[c]) for r in table)) for c in cols}
    for line in [dict(zip(cols, cols)), *table]:
        print("  ".join(line[c].ljust(width[c]) for c in cols).rstrip())
    return 0
