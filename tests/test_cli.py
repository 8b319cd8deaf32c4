"""Command-line mistakes, as a user makes them: each is one `error:` line naming the option (as
typed), the file or the robot key, exit status 2, no traceback, and nothing written; and the
CLI's small promises (negative values, aliases, defaults in the help, closed pipes, modes)."""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys

import pytest
from hypothesis import example, given, settings, strategies as st
from conftest import DEFAULT_ROBOT, REPO, assert_one_error_line, run_omnigen

from omnigen import cli
from omnigen.gen import codegen
from omnigen.model import kinematics
from omnigen.plan import paths, schedule
from omnigen.errors import ParamError, UserError
from omnigen.model.robot import load


def _robot(tmp_path, old, new, name="robot.toml"):
    text = DEFAULT_ROBOT.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


# ---- output paths: refused before any work, nothing created --------------------------------------
@pytest.mark.parametrize("plot, fragments", [
    ("x.jpg", ["--plot", "not a PNG file name", "only .png"]),
    ("x.svg", ["--plot", "not a PNG file name"]),
    ("nonexistent/dir/x.png", ["--plot", "does not exist"]),
])
@pytest.mark.parametrize("command", [["sim", "--model", "--line-mm", "300"], ["schedule", "--line-mm", "300"]])
def test_bad_plot_names_fail_first_and_write_nothing(tmp_path, command, plot, fragments):
    # a robot file that would fail if it were read: the plot is checked before any work
    bad_robot = tmp_path / "bad.toml"
    bad_robot.write_text("not toml [")
    proc = run_omnigen(*command, "--robot", bad_robot, "--plot", tmp_path / plot, cwd=tmp_path)
    assert_one_error_line(proc, *fragments)
    assert _tree(tmp_path) == ["bad.toml"]


def test_plot_parent_is_never_created(tmp_path):
    proc = run_omnigen("schedule", "--line-mm", "300", "--plot", tmp_path / "new" / "x.png")
    assert_one_error_line(proc, "--plot", str(tmp_path / "new"), "does not exist")
    assert not (tmp_path / "new").exists()


def test_plot_into_the_out_dir_the_command_creates(tmp_path):
    run_omnigen("schedule", "--line-mm", "300", "--out", tmp_path / "gen", "--plot", tmp_path / "gen" / "p.png",
                check=True)
    assert _tree(tmp_path) == ["gen", "gen/p.png", "gen/schedule.bin", "gen/schedule.c", "gen/schedule.h"]


def test_plot_that_is_a_directory(tmp_path):
    (tmp_path / "x.png").mkdir()
    proc = run_omnigen("schedule", "--line-mm", "300", "--plot", tmp_path / "x.png")
    assert_one_error_line(proc, "--plot", "is a directory")


@pytest.mark.parametrize("command", [["schedule", "--line-mm", "300"], ["generate", "--line-mm", "300"],
                                     ["tables"], ["tables", "--json"], ["build"]])
def test_out_in_an_unwritable_place(command):
    # /proc refuses new entries even to root: the OS's reason is in the line
    proc = run_omnigen(*command, "--out", "/proc/nope")
    assert_one_error_line(proc, "--out", "/proc", "No such file or directory")
    assert not os.path.exists("/proc/nope")


@pytest.mark.parametrize("command", [["schedule", "--line-mm", "300"], ["generate", "--line-mm", "300"],
                                     ["tables"], ["build"]])
def test_out_whose_parent_is_missing_or_a_file(tmp_path, command):
    proc = run_omnigen(*command, "--out", tmp_path / "a" / "b")
    assert_one_error_line(proc, "--out", str(tmp_path / "a"), "does not exist")
    (tmp_path / "f").write_text("")
    proc = run_omnigen(*command, "--out", tmp_path / "f" / "b")
    assert_one_error_line(proc, "--out", "is not a directory")
    assert _tree(tmp_path) == ["f"]


def test_out_dir_is_created_when_its_parent_exists(tmp_path):
    run_omnigen("schedule", "--line-mm", "300", "--out", tmp_path / "gen", check=True)
    assert sorted(p.name for p in (tmp_path / "gen").iterdir()) == ["schedule.bin", "schedule.c", "schedule.h"]


def test_a_file_that_cannot_be_renamed_into_place_writes_nothing(tmp_path):
    out = tmp_path / "gen"
    (out / "schedule.c").mkdir(parents=True)       # in the way of one of the three files
    proc = run_omnigen("schedule", "--line-mm", "300", "--out", out)
    assert_one_error_line(proc, "--out", "schedule.c", "a directory of that name")
    assert _tree(out) == ["schedule.c"]             # no other file, no temporary file


def test_write_targets_removes_its_temporaries_and_directories_on_an_os_error(tmp_path):
    a = tmp_path / "a"
    targets = {a / "one.txt": "1", tmp_path / "missing" / "two.txt": "2"}   # the second cannot be made
    with pytest.raises(ParamError) as e:
        codegen.write_targets(targets, make_dirs=(a,))
    assert e.value.params == ("out_dir",) and "missing" in str(e.value)
    assert "No such file or directory" in str(e.value)
    assert _tree(tmp_path) == []                    # a/ made here and removed again, no temporaries


def test_generated_files_get_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        written = codegen.write_files(tmp_path / "gen", {"a.h": "x", "b.bin": b"\0"})
    finally:
        os.umask(old)
    assert [p.stat().st_mode & 0o777 for p in written] == [0o640, 0o640]
    # and through the CLI, with this process's umask (not mkstemp's 0600)
    run_omnigen("schedule", "--line-mm", "300", "--out", tmp_path / "cli", "--plot", tmp_path / "p.png",
                check=True)
    want = 0o666 & ~old
    modes = {p.name: p.stat().st_mode & 0o777 for p in [*(tmp_path / "cli").iterdir(), tmp_path / "p.png"]}
    assert set(modes.values()) == {want}, modes


def test_tables_json_alone_writes_nothing_and_the_text_report_writes_build_gen(tmp_path):
    proc = run_omnigen("tables", "--json", cwd=tmp_path, check=True)
    assert json.loads(proc.stdout)["nodes"] > 0
    assert _tree(tmp_path) == []
    proc = run_omnigen("tables", cwd=tmp_path, check=True)
    assert _tree(tmp_path) == ["build", "build/gen", "build/gen/tables.c", "build/gen/tables.h"]
    # the text report speaks of curvature in 1/m and radii in mm, never in kappa_q32
    assert "kappa_q32" not in proc.stdout and " /m" in proc.stdout


# ---- paths that work, paths that are refused clearly ---------------------------------------------
@pytest.mark.parametrize("rows, kind", [("0,0\n500,100\n", "straight segment"),
                                        ("x_mm,y_mm\n0,0\n500,100\n900,400\n", "quadratic spline")])
def test_two_and_three_waypoints_make_a_schedule(tmp_path, rows, kind):
    f = tmp_path / "w.csv"
    f.write_text(rows)
    proc = run_omnigen("schedule", "--csv", f, check=True)
    assert kind in proc.stdout
    rep = json.loads(run_omnigen("schedule", "--csv", f, "--json", check=True).stdout)
    assert rep["max_deviation_mm"] <= 0.05
    if kind == "straight segment":
        p = paths.waypoints(str(f))
        assert p.length_mm == pytest.approx((500**2 + 100**2) ** 0.5, rel=1e-9)
        assert max(abs(p.kappa_per_mm)) == 0.0


@pytest.mark.parametrize("args, fragments", [
    (["--y", "tan(x)", "--x-range", "0:3"], ["--y", "not continuous near x = 1.5707", "pole or a jump"]),
    (["--y", "100*tan(x/300)", "--x-range", "-600:600"], ["--y", "not continuous near x = -471.2"]),
    (["--y", "1/(x-50.3)", "--x-range", "0:100"], ["--y", "not continuous near x = 50.29"]),
    (["--y", "1/(x-1.3)^2", "--x-range", "0:3"], ["--y", "pole", "near x = 1.29"]),
    (["--y", "abs(x)", "--x-range", "-100:100"], ["--y", "corner", "near x = -0.005"]),
])
def test_poles_jumps_and_corners_name_where(args, fragments):
    assert_one_error_line(run_omnigen("schedule", *args), *fragments)


# ---- errors that blame the right thing ----------------------------------------------------------
def test_speed_from_the_robot_file_blames_the_robot_key(tmp_path):
    robot = _robot(tmp_path, "max_speed_mm_s = 120.0", "max_speed_mm_s = 2000.0")
    proc = run_omnigen("schedule", "--robot", robot, "--line-mm", "300")
    assert_one_error_line(proc, str(robot), "drive.max_speed_mm_s", "got 2000", "<= 399.99 mm/s")
    assert "--speed-mm-s" not in proc.stderr
    # only the option the user gave is named
    proc = run_omnigen("schedule", "--robot", robot, "--line-mm", "300", "--speed-mm-s", "500")
    assert_one_error_line(proc, "--speed-mm-s", "beyond the schedule format's speed range", "<= 399.99 mm/s")


def test_the_format_speed_limit_stated_is_one_the_format_takes(tmp_path):
    """400 mm/s is refused: the line said "expected <= 400.0 mm/s"; the limit it states is taken."""
    too_fast = _robot(tmp_path, "max_speed_mm_s = 120.0", "max_speed_mm_s = 400.0")
    fast = _robot(tmp_path, "max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 540.0", "fast.toml")
    fast.write_text(fast.read_text().replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 399.99"))
    assert_one_error_line(run_omnigen("schedule", "--robot", too_fast, "--line-mm", "300"), "got 400;",
                          "expected <= 399.99 mm/s")
    proc = run_omnigen("schedule", "--robot", fast, "--line-mm", "3000")
    assert proc.returncode == 0, proc.stderr


def test_servo_limit_below_straight_ahead_blames_servo_max_deg(tmp_path):
    robot = _robot(tmp_path, "max_deg = 36.0", "max_deg = 0.7")
    proc = run_omnigen("angles", "--robot", robot, "--radius-mm", "500")
    assert_one_error_line(proc, "servo.max_deg", "±12.00°", "got servo.max_deg = 0.7°", "> 12.00°")
    assert "link_wheel_angle_deg:" not in proc.stderr


def test_angles_for_a_crab_heading_and_its_range():
    out = json.loads(run_omnigen("angles", "--crab-deg", "24", "--crab-deg", "-10", "--json", check=True).stdout)
    assert out["crab_range_deg"] == pytest.approx(24.0) and out["results"] == []
    crab = {c["crab_deg"]: c for c in out["crab"]}
    # every wheel at phi: each servo its straight-ahead angle (+-12 deg) plus phi, one speed
    assert {m: v["servo_deg"] for m, v in crab[24.0]["modules"].items()} == \
        pytest.approx({"FL": 36.0, "FR": 12.0, "RL": 12.0, "RR": 36.0})
    assert all(v["heading_deg"] == -10.0 and v["speed_ratio"] == 1.0 for v in crab[-10.0]["modules"].values())
    # the swing into a crab yaws the chassis about -0.394 x phi
    assert crab[24.0]["swing_yaw_deg"] == pytest.approx(-0.394 * 24, abs=0.1)
    text = run_omnigen("angles", "--crab-deg", "10", "--radius-mm", "500", check=True).stdout
    assert "crab_range_deg ±24.00" in text.splitlines()[0]
    assert "crab +10° (the swing into it yaws the chassis -3.94°" in text and "R = 500 mm" in text
    assert_one_error_line(run_omnigen("angles", "--crab-deg", "24.5"), "--crab-deg", "24.5", "±24.00°")
    assert_one_error_line(run_omnigen("angles"), "angles: nothing to compute", "--crab-deg")


def test_low_pulse_limit_blames_the_limit_not_the_trim(tmp_path):
    robot = _robot(tmp_path, "pulse_max_us = 2000.0", "pulse_max_us = 1600.0")
    proc = run_omnigen("angles", "--robot", robot, "--radius-mm", "500")
    assert_one_error_line(proc, "servo.pulse_max_us", "FL needs 1633.3 µs", ">= 1633.3 µs")
    assert "trim_us" not in proc.stderr


@pytest.mark.parametrize("call, param", [
    (lambda r: kinematics.check_radius(r, 300.0), "radius_mm"),
    (lambda r: kinematics.check_radius(r, 0.0), "radius_mm"),
    (lambda r: schedule.check_speed(r, 500.0), "speed_mm_s"),
    (lambda r: schedule.check_speed(r, -1.0), "speed_mm_s"),
    (lambda r: schedule.schedule_for(r, paths.line(300), tolerance_mm=0), "tolerance_mm"),
    (lambda r: schedule.schedule_for(r, paths.line(300), planner="best"), "planner"),
    (lambda r: paths.circle(0), "radius_mm"),
    (lambda r: paths.line(-1), "length_mm"),
    (lambda r: paths.lane_change(100, -5), "length_mm"),
    (lambda r: paths.spiral(260, 0), "turns"),
    (lambda r: paths.explicit("x", "9:1"), "x_range"),
    (lambda r: paths.explicit("x+", "0:1"), "y_expr"),
    (lambda r: paths.parametric("t^3", "t^2", "-1:1"), "x_expr/y_expr"),
    (lambda r: paths.polar("theta", "0"), "theta_range"),
    (lambda r: paths.waypoints("/nonexistent.csv"), "csv_file"),
    (lambda r: paths.waypoints("/nonexistent.csv", smoothing_mm=-1), "smoothing_mm"),
])
def test_library_errors_name_parameters_never_options(call, param):
    robot = load(DEFAULT_ROBOT)
    with pytest.raises(ParamError) as e:
        call(robot)
    assert "/".join(e.value.params) == param
    assert str(e.value).startswith(f"{param}: ") and "--" not in str(e.value)


@pytest.mark.parametrize("args, fragments", [
    (["angles", "--radius", "300"], ["error: --radius: 300 mm needs servo FL"]),        # as typed
    (["angles", "--radius-mm", "300"], ["error: --radius-mm: 300 mm needs servo FL"]),
    (["schedule", "--circle", "0"], ["error: --circle: not a signed radius"]),
    (["schedule", "--lane-change-mm", "100", "--length", "-5"], ["error: --length: not a positive length"]),
    (["schedule", "--turns", "12"], ["error: --turns: the path is"]),
    (["schedule", "--x", "t^3", "--y", "t^2", "--t-range", "-1:1"], ["error: --x/--y: the curve has a cusp"]),
    (["schedule", "--circle-mm", "500", "--line", "20"], ["error: --line: conflicts with --circle-mm"]),
    (["tables", "--radius-min", "300"], ["error: --radius-min: 300 mm needs servo FL"]),
    (["tables", "--radius-min-mm", "-3"], ["error: --radius-min-mm: not a positive radius"]),
])
def test_the_cli_names_the_option_as_typed(args, fragments):
    assert_one_error_line(run_omnigen(*args), *fragments)


# ---- the parser -----------------------------------------------------------------------------------
@pytest.mark.parametrize("args, fragments", [
    (["angles", "--raduis", "500"], ["--raduis: unknown option", "did you mean --radius?"]),
    (["angles", "--rad", "500"], ["--rad: unknown option", "did you mean --radius?"]),
    (["schedule", "--circel", "500"], ["--circel: unknown option", "did you mean --circle?"]),
    (["tables", "--radius-mn", "400"], ["--radius-mn: unknown option", "did you mean --radius-min?"]),
    (["build", "--generate-only"], ["--generate-only: unknown option"]),
    (["--raduis", "angles"], ["--raduis: unknown option of `omnigen`"]),
])
def test_unknown_options_say_so_and_suggest(args, fragments):
    assert_one_error_line(run_omnigen(*args), *fragments)


@settings(max_examples=60, deadline=None)
@given(word=st.text(st.characters(blacklist_categories=("Cs", "Cc")), min_size=1, max_size=20)
       .filter(lambda w: not w.startswith("-") and w.strip() == w and w not in cli.SUBCOMMANDS))
@example(word="crab")
@example(word="'quoted'")
def test_any_word_that_is_no_command_is_one_line_naming_it(word):
    proc = run_omnigen(word)
    assert_one_error_line(proc, f"{cli.one_line(word)}: not a command of omnigen", "`omnigen --help`")


@pytest.mark.parametrize("word, fragments", [
    ("drvie", ["drvie: not a command of omnigen", "did you mean drive?"]),
    ("crab", ["crab: not a command of omnigen", "`omnigen drive --crab-deg PHI`"]),
    ("xyzzy", ["xyzzy: not a command of omnigen", "`omnigen --help`"]),
])
def test_an_unknown_command_lists_the_commands_help_lists(word, fragments):
    """Only the commands `omnigen --help` lists: not the build's and the benchmark's own."""
    proc = run_omnigen(word)
    assert_one_error_line(proc, *fragments)
    listed = proc.stderr.split("expected one of ", 1)[1].split(":", 1)[0].split(", ")
    assert "drive" in listed and "completion" in listed
    assert not {"size", "flash-tables", "firmware-flags", "bench", "results", "regen"} & set(listed)


@pytest.mark.parametrize("args, fragments", [
    (["calibrate", "gyro", "--port", "/nonexistent", "extra"],
     ["error: extra: not an argument of `omnigen calibrate gyro` (got 'extra';", "`omnigen calibrate gyro --help`"]),
    (["generate", "--line-mm", "300", "500", "600"], ["500: not an argument of `omnigen generate` (got '500 600';"]),
    (["upload", "a.bin", "b.bin", "--port", "/nonexistent"], ["b.bin: not an argument of `omnigen upload`"]),
])
def test_a_stray_argument_names_its_command(args, fragments):
    """argparse's own line was `omnigen: unrecognized arguments: extra`: no command, no fix."""
    assert_one_error_line(run_omnigen(*args), *fragments)


def test_negative_values_parse_as_values():
    def radii(*args):
        out = json.loads(run_omnigen("angles", *args, "--json", check=True).stdout)
        return [r["radius_mm"] for r in out["results"]]
    assert radii("--radius", "-inf", "--radius", "-500", "--radius-mm", "-1e3", "--radius", "-Infinity") == \
        [None, -500.0, -1000.0, None]
    assert radii("--radius", "inf", "--radius", "+inf", "--radius", "INF", "--radius", "infinity") == [None] * 4
    a = run_omnigen("schedule", "--circle-mm", "-500", "--json", check=True).stdout
    assert a == run_omnigen("schedule", "--circle=-500", "--json", check=True).stdout
    run_omnigen("schedule", "--y", "-x^2/1000", "--x-range", "-100:100", "--json", check=True)


@pytest.mark.parametrize("args, fragments", [
    (["angles", "--radius", "1e400"], ["--radius", "too large", "1e400"]),
    (["angles", "--radius", "-1e400"], ["--radius", "too large"]),
    (["angles", "--radius", "nan"], ["--radius", "not a number"]),
    (["schedule", "--circle-mm", "1e400"], ["--circle-mm", "too large"]),
    (["schedule", "--speed-mm-s", "1e999"], ["--speed-mm-s", "too large"]),
    (["schedule", "--line", "inf"], ["--line", "not finite"]),
    (["tables", "--radius-min-mm", "-inf"], ["--radius-min-mm", "not finite"]),
    (["angles"], ["angles: nothing to compute", "--radius-mm", "--crab-deg"]),
])
def test_numbers_that_are_not_numbers(args, fragments):
    assert_one_error_line(run_omnigen(*args), *fragments)


def test_old_spellings_are_aliases_and_the_help_shows_the_new_one_first():
    for old, new in (("--circle", "--circle-mm"), ("--line", "--line-mm"), ("--figure8", "--figure8-mm")):
        assert run_omnigen("schedule", old, "600", "--json", check=True).stdout == \
            run_omnigen("schedule", new, "600", "--json", check=True).stdout
    lane = run_omnigen("schedule", "--lane-change", "200", "--length", "1500", "--json", check=True).stdout
    assert lane == run_omnigen("schedule", "--lane-change-mm", "200", "--length-mm", "1500", "--json",
                               check=True).stdout
    helps = run_omnigen("schedule", "--help", check=True).stdout
    for s in ("--circle-mm R, --circle R", "--line-mm L, --line L", "--lane-change-mm OFFSET, --lane-change",
              "--length-mm L, --length L", "--figure8-mm R, --figure8 R"):
        assert s in helps, s
    assert "--radius-mm R, --radius R" in run_omnigen("angles", "--help", check=True).stdout
    assert "--radius-min-mm MM, --radius-min MM" in run_omnigen("tables", "--help", check=True).stdout


def test_every_option_states_its_default():
    from omnigen.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for command in ("angles", "tables", "schedule", "generate", "build", "sim"):
        for action in sub.choices[command]._actions:
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                text = action.help or ""
                if "default" not in text:
                    missing.append(f"{command} {action.option_strings[0]}")
                if "until `omnigen" in text or "generate-only" in text:
                    missing.append(f"{command} {action.option_strings[0]}: speaks of the tool's history")
    assert missing == []


def test_debug_after_the_subcommand_shows_the_traceback():
    proc = run_omnigen("angles", "--radius", "300", "--debug")
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "ParamError" in proc.stderr


def test_a_closed_stdout_is_exit_141_and_silent():
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "angles", "--radius", "500"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    proc.stdout.close()         # the reader is gone before the first line is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141 and err == ""


# ---- angles: pulses and limits -----------------------------------------------------------------
def test_pulse_limits_bound_radius_min_and_angles_prints_pulses(tmp_path):
    """pulse_max 1800 µs: FL would need 1897 µs at R = 330 mm; radius_min grows until every pulse,
    with any trim the firmware accepts (servo.trim_range_us), stays within the limits, so 330 mm
    is refused quoting it, and every accepted command fits (no limit mark)."""
    robot = _robot(tmp_path, "pulse_max_us = 2000.0", "pulse_max_us = 1800.0")
    proc = run_omnigen("angles", "--robot", robot, "--radius-mm", "330")
    assert proc.returncode == 2 and "radius_min_mm = " in proc.stderr and proc.stderr.count("\n") == 1
    rmin = float(re.search(r"radius_min_mm = ([0-9.]+)", proc.stderr).group(1))
    assert rmin > 400
    out = run_omnigen("angles", "--robot", robot, "--radius-mm", str(math.ceil(rmin)), check=True).stdout
    assert not any(line.endswith(" !") for line in out.splitlines())
    rep = json.loads(run_omnigen("angles", "--robot", robot, "--radius-mm", str(math.ceil(rmin)), "--json",
                                 check=True).stdout)
    fl = rep["results"][0]["modules"]["FL"]["pulse_us"]
    assert fl <= 1800 - 50 + 1e-6 and fl > 1800 - 50 - 2        # at radius_min: the limit less the trim range


# ---- the robot file -------------------------------------------------------------------------------
def test_wheel_radius_is_optional(tmp_path):
    robot = _robot(tmp_path, "wheel_radius_mm = 30.0\n", "")
    assert load(robot).geometry.wheel_radius_mm == 30.0
    run_omnigen("angles", "--robot", robot, "--radius-mm", "500", check=True)


def test_a_user_error_is_still_a_user_error():
    # ParamError is a UserError: library callers that catch UserError keep working
    assert issubclass(ParamError, UserError)
    e = ParamError(("a_mm", "b_mm"), "bad (got 1; expected 2)", 1)
    assert str(e) == "a_mm/b_mm: bad (got 1; expected 2)" and e.value == 1
    assert str(e.renamed({"a_mm": "--a-mm"})) == "--a-mm/b_mm: bad (got 1; expected 2)"


# ---- sim: an obstacle that never clears ----------------------------------------------------------
@pytest.mark.simavr
def test_an_obstacle_that_never_clears_is_a_report_not_a_traceback(tmp_path):
    scenario = tmp_path / "never.txt"
    scenario.write_text("1.0 FL 0\n")           # active low: an obstacle from 1 s on, for good
    proc = run_omnigen("sim", "--line-mm", "500", "--scenario", scenario, "--json", check=True)
    rep = json.loads(proc.stdout)
    assert rep["finished"] is False
    assert [(s["t_s"], s["cleared_t_s"]) for s in rep["stops"]] == [(1.0, None)]
    text = run_omnigen("sim", "--line-mm", "500", "--scenario", scenario, check=True).stdout
    assert "never cleared" in text and "NOT FINISHED: held by an obstacle from 1.000 s" in text
    # cleared after a second: finished, and the stop says when it cleared
    scenario.write_text("1.0 FL 0\n2.0 FL 1\n")
    rep = json.loads(run_omnigen("sim", "--line-mm", "500", "--scenario", scenario, "--json", check=True).stdout)
    assert rep["finished"] is True and rep["stops"][0]["cleared_t_s"] == 2.0


# ---- start-up: the link commands load neither numpy nor the other commands ---------------------------
def test_subcommand_table_matches_what_the_modules_register():
    import argparse

    from omnigen import cli
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    registered = {name: p.get_default("func").__module__.rsplit(".", 1)[-1]
                  for name, p in sub.choices.items() if p.get_default("func")}
    assert {n: m for n, m in cli.SUBCOMMANDS.items() if n in registered} == registered
    assert set(cli.SUBCOMMANDS) == set(sub.choices)


@pytest.mark.parametrize("command", ["stop", "status", "drive", "run", "monitor", "upload"])
def test_link_commands_start_without_numpy(command):
    """`omnigen stop` must write its first byte fast: its parser and its command's imports leave
    numpy (and every other command module) out. Checked in a fresh interpreter."""
    code = ("import sys; from omnigen import cli; cli.build_parser(only=%r); "
            "import omnigen.link.session, omnigen.link.protocol; "
            "bad = [m for m in sys.modules if m == 'numpy' or (m.startswith('omnigen.commands.') "
            "and m not in ('omnigen.commands.link', 'omnigen.commands.args'))]; print(bad)") % command
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_import_of_the_cli_loads_no_command():
    code = "import sys, omnigen.cli; print([m for m in sys.modules if m == 'numpy' or m.startswith('omnigen.commands.')])"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.stdout.strip() == "[]", proc.stderr


HEAVY = ("numpy", "scipy", "matplotlib", "shapely", "jinja2")


def _heavy_loaded(code: str) -> list[str]:
    """The heavy libraries loaded once `code` ran, in a fresh interpreter."""
    code += f"\nimport sys; print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return eval(proc.stdout.strip().splitlines()[-1])


def test_full_parser_loads_no_heavy_library():
    """`omnigen --help` builds every command's parser: no numerical or template library for it."""
    assert _heavy_loaded("from omnigen import cli; cli.build_parser()") == []


def test_config_help_loads_no_heavy_library():
    code = ("import contextlib, io\nfrom omnigen import cli\nout = io.StringIO()\n"
            "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n"
            "    cli.main(['config', '--help'])\nassert 'usage: omnigen config' in out.getvalue(), out.getvalue()")
    assert _heavy_loaded(code) == []


def test_config_opens_the_port_before_the_ranges():
    """With nothing to check, `omnigen config` opens the port before working out the settings'
    ranges (scipy.optimize): a port that does not open fails before scipy is loaded."""
    code = ("import contextlib, io\nfrom omnigen import cli\nerr = io.StringIO()\n"
            "with contextlib.redirect_stderr(err), contextlib.suppress(SystemExit):\n"
            "    cli.main(['config', '--port', '/nonexistent/tty'])\n"
            "assert 'error:' in err.getvalue() and '/nonexistent/tty' in err.getvalue(), err.getvalue()")
    assert not [m for m in _heavy_loaded(code) if m.split(".")[0] != "numpy"]


def test_size_names_a_missing_elf_or_object_dir(tmp_path):
    # make's hidden helper, run by hand on a build that is not there: one line, not a traceback
    assert_one_error_line(run_omnigen("size", tmp_path / "none.elf", tmp_path), "none.elf", "no such file")
    elf = tmp_path / "omnigen.elf"
    elf.write_bytes(b"")
    assert_one_error_line(run_omnigen("size", elf, tmp_path / "fw"), "fw", "no such directory")
