"""`omnigen completion bash|zsh|fish` (omnigen/commands/completion.py): the bash script loads
in a real bash and completes commands, options, choices and robot files the way bash would
call it; the zsh and fish scripts cover every command and option of the parser."""
from __future__ import annotations

import subprocess

import pytest
from conftest import run_omnigen

from omnigen.cli import build_parser
from omnigen.commands.completion import script


@pytest.fixture(scope="module")
def bash_script(tmp_path_factory):
    proc = run_omnigen("completion", "bash", check=True)
    path = tmp_path_factory.mktemp("completion") / "omnigen.bash"
    path.write_text(proc.stdout)
    return path


def test_the_bash_script_loads():
    proc = run_omnigen("completion", "bash", check=True)
    shell = subprocess.run(["bash", "-c", "source /dev/stdin && complete -p omnigen"], input=proc.stdout,
                           capture_output=True, text=True, timeout=30)
    assert shell.returncode == 0, shell.stderr
    assert shell.stdout.strip().endswith(" omnigen") and "-F _shtab_omnigen" in shell.stdout
    assert shell.stderr == ""


def _complete(bash_script, cwd, *words) -> list[str]:
    """What bash offers for the last of `words`, calling the completion function as bash does."""
    quoted = " ".join(f"'{w}'" for w in words)
    code = (f"source {bash_script}\nCOMP_WORDS=({quoted}); COMP_CWORD={len(words) - 1}\n"
            f"COMP_LINE=\"${{COMP_WORDS[*]}}\"; COMP_POINT=${{#COMP_LINE}}\n"
            "_shtab_omnigen; printf '%s\\n' \"${COMPREPLY[@]}\"")
    proc = subprocess.run(["bash", "-c", code], cwd=cwd, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return [w for w in proc.stdout.splitlines() if w]


def test_bash_completes_commands_options_choices_and_robot_files(bash_script, tmp_path):
    (tmp_path / "robots").mkdir()
    for name in ("mine.toml", "notes.txt", "robots/other.toml"):
        (tmp_path / name).write_text("")
    assert _complete(bash_script, tmp_path, "omnigen", "sta") == ["status"]
    assert set(_complete(bash_script, tmp_path, "omnigen", "cal")) == {"calibrate"}
    assert "--radius-mm" in _complete(bash_script, tmp_path, "omnigen", "angles", "--ra")
    assert "--crab-deg" in _complete(bash_script, tmp_path, "omnigen", "drive", "--cr")
    assert set(_complete(bash_script, tmp_path, "omnigen", "schedule", "--planner", "")) == {"track", "clamp"}
    assert set(_complete(bash_script, tmp_path, "omnigen", "completion", "")) == {"bash", "zsh", "fish"}
    # robot files: *.toml and directories to look into, nothing else
    assert set(_complete(bash_script, tmp_path, "omnigen", "angles", "--robot", "")) == {"mine.toml", "robots/"}
    assert _complete(bash_script, tmp_path, "omnigen", "status", "--robot", "robots/") == ["robots/other.toml"]


def test_zsh_and_fish_cover_every_command_and_option():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for shell in ("zsh", "fish"):
        text = script(build_parser(), shell)
        for name, child in sub.choices.items():
            assert name in text, (shell, name)
            for action in child._actions:
                for opt in action.option_strings:
                    if opt.startswith("--"):
                        assert opt.lstrip("-") in text, (shell, name, opt)
        assert ("*.toml" if shell == "zsh" else ".toml") in text       # robot files


def test_an_unknown_shell_is_one_error_line():
    proc = run_omnigen("completion", "tcsh")
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1
    assert "bash" in proc.stderr
