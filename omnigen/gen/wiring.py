"""The robot's pins as a table: one row per signal, its port pin, the board's header name and
what drives it. `omnigen wiring` prints it; `omnigen flash --fuses` checks fuses against the pins
it names."""
from __future__ import annotations


def rows(robot) -> list[dict]:
    """One row per signal: signal, pin (the port pin), header (the board's name, or ""), what
    drives it."""
    from .. import mcu
    from .board import probe_pin
    from ..model.boards import board_for
    from ..model.chassis import MODULES
    part = mcu.part_of(robot)
    board = board_for(part.name)

    def row(signal: str, pin: str, what: str) -> dict:
        return {"signal": signal, "pin": pin, "header": (board.board_name(pin) or "") if board else "", "drives": what}

    p = robot.pins
    out = [row(f"servo {m}", p.servo[m].name, f"OC{part.servo_pins[p.servo[m].name]} (Timer"
                                             f"{part.servo_pins[p.servo[m].name][0]}, 16-bit)") for m in MODULES]
    for side, pin in (("left", p.motor_left), ("right", p.motor_right)):
        o = part.motor_pins[pin.name]
        out.append(row(f"motor {side} PWM", pin.name, f"OC{o.timer}{o.channel} (Timer{o.timer}, 8-bit)"))
    out += [row(f"motor {m} direction", p.dir[m].name, "GPIO out, high = forward") for m in MODULES]
    out += [row(f"IR {m}", p.ir[m].name, "GPIO in, pull-up") for m in MODULES]
    if robot.battery is not None:
        out.append(row("battery divider", robot.battery.pin.name, f"ADC{robot.battery.adc_channel}"))
    if robot.imu is not None:
        scl, sda = part.twi_pins
        where = f"gyro at {robot.imu.address:#04x}"
        out += [row("gyro SCL", scl, f"TWI SCL ({where})"), row("gyro SDA", sda, f"TWI SDA ({where})")]
    if robot.encoders is not None:
        for side in ("left", "right"):
            e = getattr(robot.encoders, side)
            out += [row(f"encoder {side} A", e.a.name, f"INT{e.int_n}, any edge"),
                    row(f"encoder {side} B", e.b.name, "GPIO in, read in the A handler")]
    rx, tx = part.uart0_pins
    out += [row("serial link RX", rx, "USART0 RXD0"), row("serial link TX", tx, "USART0 TXD0")]
    out.append(row("tick probe", probe_pin(robot)["pin"], "GPIO out, high while the tick runs"))
    return out
