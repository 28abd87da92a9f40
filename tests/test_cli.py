"""torchrl_bldg.cli: one ``error: …`` line instead of a traceback, exit 2 for bad input and 1 for a
runtime failure, ``--debug`` / ``TORCHRL_BLDG_DEBUG=1`` for the traceback; used by
``python -m torchrl_bldg.generation.generate`` (bad weather files) and ``analysis.merge_eval``
(tests/test_merge_eval.py)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_bldg import cli
from torchrl_bldg.cli import ArgumentParser, run_main

ROOT = Path(__file__).resolve().parents[1]


def test_cli_module_imports_nothing_of_the_package():
    tree = ast.parse((ROOT / "torchrl_bldg" / "cli.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0 and not (node.module or "").startswith("torchrl_bldg"), ast.dump(node)
        elif isinstance(node, ast.Import):
            assert not any(a.name.startswith("torchrl_bldg") for a in node.names), ast.dump(node)
    code = "import sys, torchrl_bldg.cli; print(sorted(m for m in sys.modules if m.startswith('torchrl_bldg')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out.replace("'", '"')) == ["torchrl_bldg", "torchrl_bldg.cli"]


def _raiser(exc):
    def main(argv):
        raise exc

    return main


@pytest.mark.parametrize(
    "exc, code, line",
    [
        (ValueError("bad value in x.csv"), 2, "error: bad value in x.csv"),
        (FileNotFoundError("weather file 'x' not found"), 2, "error: weather file 'x' not found"),
        (IsADirectoryError("a folder"), 2, "error: a folder"),
        (json.JSONDecodeError("Expecting value", "{", 0), 2, "error: Expecting value: line 1 column 1 (char 0)"),
        (cli.InputError("no such case"), 2, "error: no such case"),
        (RuntimeError("solver diverged"), 1, "error: RuntimeError: solver diverged"),
        (KeyError("T_9"), 1, "error: KeyError: T_9"),
        (ZeroDivisionError(), 1, "error: ZeroDivisionError"),
        (RuntimeError("EnergyPlus exited with code 1:\n** Severe ** x\n** Fatal ** y"), 1,
         "error: RuntimeError: EnergyPlus exited with code 1 "
         "[2 more lines: rerun with --debug or TORCHRL_BLDG_DEBUG=1]"),
        (KeyboardInterrupt(), 130, "error: interrupted"),
    ],
)  # fmt: skip
def test_errors_become_one_line_and_an_exit_status(capsys, monkeypatch, exc, code, line):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    assert run_main(_raiser(exc), []) == code
    err = capsys.readouterr().err
    assert err == line + "\n"


def test_debug_flag_and_environment_show_the_traceback(capsys, monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    seen = []

    def main(argv):
        seen.append(list(argv))
        raise RuntimeError("first line\nsecond line")

    assert run_main(main, ["a", "--debug", "b"]) == 1
    assert seen[-1] == ["a", "b"]  # the tool never sees --debug
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "second line" in err
    assert err.splitlines()[-1] == "error: RuntimeError: first line"
    for value, shown in (("1", True), ("true", True), ("0", False), ("", False)):
        monkeypatch.setenv(cli.DEBUG_ENV, value)
        assert run_main(main, ["x"]) == 1
        assert ("Traceback" in capsys.readouterr().err) is shown


def test_format_error_whole_message_on_request():
    e = RuntimeError("EnergyPlus exited with code 1:\n** Fatal ** y")
    assert cli.format_error(e) == (
        "error: RuntimeError: EnergyPlus exited with code 1 [1 more lines: rerun with --debug or TORCHRL_BLDG_DEBUG=1]"
    )
    assert cli.format_error(e, hint=False) == "error: RuntimeError: EnergyPlus exited with code 1"
    assert cli.format_error(e, full=True) == "error: RuntimeError: EnergyPlus exited with code 1:\n** Fatal ** y"
    assert cli.exit_code_for(e) == 1 and cli.exit_code_for(ValueError()) == 2


def test_status_of_a_successful_main_and_system_exit(capsys):
    assert run_main(lambda argv: None, []) == 0
    assert run_main(lambda argv: 0, []) == 0
    assert run_main(lambda argv: 3, []) == 3
    assert run_main(_raiser(SystemExit(0)), []) == 0
    assert run_main(_raiser(SystemExit(None)), []) == 0
    assert run_main(_raiser(SystemExit(4)), []) == 4
    assert run_main(_raiser(SystemExit("stopped: reason")), []) == 1
    assert capsys.readouterr().err == "error: stopped: reason\n"


def test_argument_errors_are_one_line_exit_2(capsys):
    def main(argv):
        ap = ArgumentParser(prog="tool")
        ap.add_argument("--n", type=int, required=True)
        ap.parse_args(argv)

    assert run_main(main, ["--n", "x"]) == 2
    assert capsys.readouterr().err == "error: tool: argument --n: invalid int value: 'x' (see --help)\n"
    assert run_main(main, []) == 2
    assert capsys.readouterr().err == "error: tool: the following arguments are required: --n (see --help)\n"
    assert run_main(main, ["--help"]) == 0
    assert "usage: tool" in capsys.readouterr().out


# ------------------------------------------------------------------------------ generation CLI
def _tampa_with(tmp_path, name, transform):
    from torchrl_bldg.energyplus.model import weather_path

    lines = weather_path("USA_FL_Tampa.Intl.AP.722110_TMY3.epw").read_text().splitlines()
    p = tmp_path / name
    p.write_text("\n".join(transform(lines)) + "\n")
    return p


def _set_field(lines, line_no, k, text):
    f = lines[line_no - 1].split(",")
    f[k - 1] = text
    lines[line_no - 1] = ",".join(f)
    return lines


def test_generate_with_a_bad_weather_file_prints_one_line_exit_2(tmp_path):
    """``python -m torchrl_bldg.generation.generate`` with a non-numeric radiation (EnergyPlus
    would stop with 'exited with code 1' when the run reached that hour)."""
    bad = _tampa_with(tmp_path, "nonnum.epw", lambda ls: _set_field(ls, 5000, 14, "x"))
    cmd = [
        sys.executable,
        "-m",
        "torchrl_bldg.generation.generate",
        "--epw",
        str(bad),
        "--out",
        str(tmp_path / "o"),
        "--no-progress",
    ]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == (
        f"error: {bad}: line 5000 field 14 (Global Horizontal Radiation) is 'x', not a number; record 07/27 hour 24\n"
    )
    assert not (tmp_path / "o").exists()
    proc = subprocess.run(cmd + ["--debug"], cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 2 and "Traceback (most recent call last)" in proc.stderr and "EPWError" in proc.stderr


@pytest.mark.parametrize(
    "case, match",
    [
        ("missing", r"^error: weather file '.*nope\.epw' not found \(not a path, nor one of \["),
        (
            "truncated",
            r"^error: .*trunc\.epw: file ends after line 3000 \(05/05 hour 16\) with 2992 records; .* needs 8760",
        ),
        (
            "out of range",
            r"^error: .*hot\.epw: line 301 field 7 \(Dry Bulb Temperature\) is '1e6', outside -70 < value < 70 degC",
        ),
        ("fit-only, no dataset", r"^error: .*empty: "),
        (
            "bad option",
            r"^error: python -m torchrl_bldg.generation.generate: "
            r"give either --out or --shipped, not both \(see --help\)$",
        ),
    ],
)
def test_generate_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, case, match):
    from torchrl_bldg.generation import generate as gen

    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    monkeypatch.setattr(gen, "generate", lambda *a, **k: pytest.fail("EnergyPlus must not run"))
    out = ["--out", str(tmp_path / "o"), "--no-progress"]
    args = {
        "missing": ["--epw", str(tmp_path / "nope.epw"), *out],
        "truncated": ["--epw", str(_tampa_with(tmp_path, "trunc.epw", lambda ls: ls[:3000])), *out],
        "out of range": [
            "--epw",
            str(_tampa_with(tmp_path, "hot.epw", lambda ls: _set_field(ls, 301, 7, "1e6"))),
            *out,
        ],
        "fit-only, no dataset": ["--fit-only", "--out", str(tmp_path / "empty"), "--no-progress"],
        "bad option": ["--shipped", "--out", "x"],
    }[case]
    capsys.readouterr()
    assert gen.cli(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert __import__("re").search(match, err), err


def test_generate_runtime_failure_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    from torchrl_bldg.energyplus.cosim import CosimulationError
    from torchrl_bldg.generation import generate as gen

    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)

    def fail(*a, **k):
        raise CosimulationError("EnergyPlus exited with code 1:\n   ** Severe  ** something\n   **  Fatal  ** stop")

    monkeypatch.setattr(gen, "generate", fail)
    capsys.readouterr()
    assert gen.cli(["--out", str(tmp_path / "o"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert err == (
        "error: CosimulationError: EnergyPlus exited with code 1 "
        "[2 more lines: rerun with --debug or TORCHRL_BLDG_DEBUG=1]\n"
    )
    assert gen.cli(["--out", str(tmp_path / "o"), "--no-progress", "--debug"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "**  Fatal  ** stop" in err
    assert err.splitlines()[-1] == "error: CosimulationError: EnergyPlus exited with code 1"
