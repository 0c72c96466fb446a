"""Bad mission files and command-line arguments: a one-line error and the documented exit code
(docs/api.md): ``mission check`` 1 for a file it can read but rejects, 2 for an unreadable one;
``mission run`` 2 for anything no vehicle could accept (it is not sent); argparse errors 2."""
from __future__ import annotations

import pytest

from groundstation.cli import main as gs_main
from onboard.comms import free_tcp_port

HEAD = 'schema_version = 1\nmission_id = "m"\n'
TAKEOFF = '[[steps]]\ntype = "takeoff"\naltitude_m = 1.0\n'

# name: (file content, check exit, needle in its output, run exit (None: not tried), needle in
# run's error (default: the same))
FILES = {
    "bad TOML": (HEAD + "description = \n", 2, "not valid TOML", 2),
    "not UTF-8": (b"\xff\xfe" + HEAD.encode(), 2, "not valid TOML", 2),
    "deeply nested": ("a = " + "[" * 3000 + "]" * 3000 + "\n", 2, "nested too deeply", 2),
    "no schema_version": ('mission_id = "m"\n' + TAKEOFF, 1, "`schema_version`", 2),
    "another version": (HEAD.replace("= 1", "= 7") + TAKEOFF, 1, "unsupported schema_version 7", 2),
    "unknown top-level key": (HEAD + "priority = 3\n" + TAKEOFF, 1, "unknown field `priority`", 2),
    "unknown step key": (HEAD + TAKEOFF + "speed = 2\n", 1, "unknown field `speed`", 2),
    "unknown step type": (HEAD + '[[steps]]\ntype = "loop"\n', 1, "Invalid value 'loop'", 2),
    "nan": (HEAD + TAKEOFF.replace("1.0", "nan"), 1, "not a finite number: altitude_m = nan", 2,
            "not a finite number: steps[0].altitude_m = nan"),
    "inf": (HEAD + TAKEOFF + '[[steps]]\ntype = "goto"\npos_enu_m = [inf, 0, 1]\n', 1,
            "not a finite number: pos_enu_m[0] = inf", 2, "steps[1].pos_enu_m[0] = inf"),
    "negative duration": (HEAD + TAKEOFF + '[[steps]]\ntype = "hold"\nduration_s = -1.0\n', 1,
                          "duration_s -1 must be in [0, 600]", None),
    "huge step count": (HEAD + '[[steps]]\ntype = "hold"\nduration_s = 1.0\n' * 3000, 1,
                        "3000 steps, more than 200", 2),
    "huge loop count": (HEAD + TAKEOFF + '[[steps]]\ntype = "figure8"\nv_max_m_s = 1.0\n'
                        'loops = 9223372036854775807\n', 1, "loops 9223372036854775807 must be in", None),
    "too large a file": (HEAD + "description = '" + "x" * (1024 * 1024) + "'\n", 2,
                         "larger than 1048576 bytes", 2),
}


def gs(argv: list[str]) -> int:
    """The exit code of ``ringrotor-gs argv`` (argparse errors exit through SystemExit)."""
    try:
        return gs_main(argv)
    except SystemExit as exc:
        return exc.code


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ringrotor-gs"), err
    return lines[0]


@pytest.mark.parametrize("case", sorted(FILES))
def test_that_a_bad_mission_file_gives_a_clear_error_and_the_documented_exit_code(
        case, tmp_path, capsys):
    content, check_rc, needle, run_rc, *run_needle = FILES[case]
    path = tmp_path / "m.toml"
    (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    assert gs(["mission", "check", str(path)]) == check_rc
    out, err = capsys.readouterr()
    if check_rc == 2:
        assert needle in _one_error_line(err)
    else:
        assert "REJECTED" in out and needle in out and not err
    if run_rc is not None:  # nothing listens: a mission that were sent would fail to connect
        rc = gs(["mission", "run", "v1", str(path), "--zenoh-connect",
                      f"tcp/127.0.0.1:{free_tcp_port()}", "--timeout-s", "0.5"])
        line = _one_error_line(capsys.readouterr().err)
        assert rc == run_rc and "cannot open" not in line and (run_needle or [needle])[0] in line


def test_that_a_missing_mission_file_is_a_one_line_error(tmp_path, capsys):
    assert gs(["mission", "check", str(tmp_path / "none.toml")]) == 2
    assert "cannot read" in _one_error_line(capsys.readouterr().err)


ARGS = {
    "nan size": ["morph", "v1", "nan"],
    "inf size": ["morph", "v1", "inf"],
    "text size": ["morph", "v1", "big"],
    "nan position": ["grasp", "v1", "--at", "1", "nan", "1", "--object", "express_box"],
    "missing coordinate": ["grasp", "v1", "--at", "1", "2"],
    "negative timeout": ["abort", "v1", "--timeout-s", "-1"],
    "zero timeout": ["fleet", "--timeout-s", "0"],
    "infinite finish timeout": ["mission", "run", "v1", "missions/gap_horizontal.toml",
                                "--finish-timeout-s", "inf"],
    "battery above 1": ["mission", "check", "missions/gap_horizontal.toml", "--battery-frac", "2"],
    "nan start": ["mission", "check", "missions/gap_horizontal.toml", "--start-enu-m", "nan", "0", "0"],
    "zero rate": ["watch", "--rate-hz", "0"],
    "unknown option": ["fleet", "--colour"],
    "bad vehicle id": ["abort", "v1/../x"],
    "reserved vehicle id": ["estop", "gs"],
}


@pytest.mark.parametrize("case", sorted(ARGS))
def test_that_bad_command_line_arguments_are_a_one_line_error_with_exit_2(case, capsys):
    assert gs(ARGS[case]) == 2
    _one_error_line(capsys.readouterr().err)
