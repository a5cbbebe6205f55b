"""The README is tested: every ```python block runs, every `vgjax ...` line names real
commands and flags, the shown `vgjax calibrate` output is what the command prints, and
the project-file example is a valid project file.

Python blocks run in a temporary folder that sees the repository's `tests/data` and
`benchmarks/results` (the paths the README uses), at the shorter record lengths of
`SMALLER` (each substitution must apply, so a README edit cannot slip past it)."""

import re
import shlex
from pathlib import Path

import pytest

import vgjax.cli

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = [(m.group(1), m.group(2)) for m in re.finditer(r"^```(\w*)\n(.*?)^```", README, re.S | re.M)]
PYTHON = [text for lang, text in BLOCKS if lang == "python"]


def _shell_lines() -> list[str]:
    """`vgjax ...` lines of the shell and plain blocks (with their indented `[...]`
    continuation lines), and the inline `vgjax ...` spans of the prose."""
    lines = []
    for lang, text in BLOCKS:
        if lang not in ("bash", ""):
            continue
        for line in text.splitlines():
            if re.match(r"(\$ )?vgjax ", line.strip()):
                lines.append(line.strip())
            elif lines and line.startswith(" ") and line.strip().startswith("[") and lines[-1].startswith("vgjax"):
                lines[-1] += " " + line.strip()
    return lines + re.findall(r"`(vgjax [^`]+)`", README)


SHELL = _shell_lines()
#: (README text, what the test runs instead): the README's record lengths, shortened, at the
#: sizes of ``tests/test_refine.py``'s ``SMALL`` (8 s, 6 targets), whose compiled programs the
#: persistent compilation cache then shares with these blocks
SMALLER = [("duration=60.0", "duration=8.0, n_targets=6"), ("ex.fs, 60.0,", "ex.fs, 8.0,")]


@pytest.fixture
def readme_folder(tmp_path, monkeypatch):
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(ROOT / "tests" / "data")
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "results").symlink_to(ROOT / "benchmarks" / "results")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    return tmp_path


def test_readme_has_what_this_test_runs():
    assert len(PYTHON) >= 4 and len(SHELL) >= 6
    for old, _ in SMALLER:
        assert any(old in text for text in PYTHON), f"README no longer contains {old!r}: update SMALLER"


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(PYTHON)), ids=lambda i: f"block{i + 1}")
def test_python_block_runs(index, readme_folder):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    code = PYTHON[index]
    for old, new in SMALLER:
        code = code.replace(old, new)
    try:
        exec(compile(code, f"README.md python block {index + 1}", "exec"), {"__name__": "__readme__"})
    finally:
        plt.close("all")


def test_every_vgjax_line_names_real_commands_and_flags(capsys):
    def _help(command: str) -> str:
        with pytest.raises(SystemExit) as done:
            vgjax.cli.main([command, "--help"])
        assert done.value.code == 0, capsys.readouterr().out
        return capsys.readouterr().out

    helps = {}
    for line in SHELL:
        words = line.removeprefix("$ ").split("#")[0].split()
        command = words[1]
        if command.startswith("--"):  # `vgjax --debug demo`
            command = words[2]
        helps.setdefault(command, _help(command))
        for flag in re.findall(r"(?<![\w-])(--[a-z][a-z-]*|-o)\b", line):
            assert re.search(rf"(?<![\w-]){re.escape(flag)}\b", helps[command]), f"{line!r}: {flag} is not a flag"


def test_shown_calibrate_output_is_what_it_prints(readme_folder, capsys):
    shown = README[README.index("$ vgjax calibrate"):].split("```")[0].splitlines()
    argv = shlex.split(shown[0].removeprefix("$ vgjax "))
    assert vgjax.cli.main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    for line in shown[1:]:
        if line.strip():
            assert line in printed, f"README shows {line!r}; the command printed {printed}"


def test_project_file_example_is_valid(tmp_path):
    from vgjax.project import load_project

    text = next(text for lang, text in BLOCKS if lang == "toml")
    path = tmp_path / "project.toml"
    path.write_text(text)
    config = load_project(path)
    assert config["identification"]["robust"] == "huber"
