"""The command line: files written, errors as one line with exit status 2."""

import hashlib
import json
import math
import os

import numpy as np
import pytest

from nhcontrol.cli import main


def test_simulate_writes_csv_json_png(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--t-final", "6", "--out", str(out)]) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    for col in "t,x,y,theta,x_ref,y_ref,theta_ref,tau_r,tau_l".split(","):
        assert col in header
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape == (601, len(header)) and np.all(np.isfinite(data))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["reference"] == "circle"
    assert summary["metrics"]["max_position_error"] < 0.01
    assert (out / "simulation.png").read_bytes()[:4] == b"\x89PNG"
    assert "max position error" in capsys.readouterr().out


@pytest.mark.parametrize("x0", [["--x0", "-3,2,-60"], ["--x0=-3,2,-60"]])
def test_negative_values_as_a_user_types_them(tmp_path, x0):
    out = tmp_path / "neg"
    assert main(["simulate", "--t-final", "1", *x0, "--uncertainty", "-0.1",
                 "--out", str(out)]) == 0
    first = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)[0]
    np.testing.assert_allclose(first[1:4], [-3, 2, np.radians(-60)])


@pytest.mark.parametrize("argv, match", [
    (["simulate", "--x0", "1,2"], "X,Y,THETA_DEG"),
    (["simulate", "--reference", "square"], "invalid choice"),
    (["simulate", "--t-final", "-2"], "positive"),
    (["simulate", "--uncertainty", "abc"], "expected a number"),
    (["simulate", "--reference", "posture", "--x0", "1,1,0", "--t-final", "1"], "C3"),
    (["simulate", "--noise", "0.01", "--t-final", "1"], "needs an estimator"),
    (["simulate", "--actuator", "lag", "--actuator-param", "T=-1", "--t-final", "1"],
     "act_T must be a finite number > 0, got -1.0"),
    (["simulate", "--actuator-param", "T=0.1"], "the 'ideal' actuator takes no parameters"),
    (["simulate", "--actuator", "lag", "--actuator-param", "T"], "expected NAME=VALUE"),
    (["simulate", "--robot", "r2d2"], "invalid choice")])
def test_bad_input_is_one_line_and_exit_2(argv, match, capsys, tmp_path):
    argv = [*argv, "--out", str(tmp_path)]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert match in err and "Traceback" not in err


def test_failed_run_leaves_earlier_results_untouched(tmp_path):
    out = tmp_path / "keep"
    assert main(["simulate", "--t-final", "1", "--out", str(out)]) == 0
    before = (out / "trajectory.csv").read_bytes()
    assert main(["simulate", "--reference", "posture", "--estimator", "hgo", "--t-final", "2",
                 "--tau-max", "inf", "--out", str(out)]) == 2  # diverges: peaking, no bound
    assert (out / "trajectory.csv").read_bytes() == before
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [".nhcontrol.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["keep"]  # no temporary sibling


def test_result_files_get_the_users_usual_permissions(tmp_path):
    import os

    from nhcontrol.io import write_json
    path = write_json({"a": 1}, tmp_path / "r.json")
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


# ------------------------------------------------------- runs that can be repeated

def test_simulate_from_its_summary_reproduces_the_trajectory_byte_for_byte(tmp_path):
    first, again = tmp_path / "first", tmp_path / "again"
    assert main(["simulate", "--estimator", "hgo", "--t-final", "0.5", "--x0", "-0.2,0.9,-40",
                 "--xhat0", "0.1,0.6,30", "--eps", "0.02", "--tau-max", "30",
                 "--uncertainty", "-0.1", "--out", str(first)]) == 0
    summary = json.loads((first / "summary.json").read_text())
    _as_if_a_user_and_a_gif_were_there(first, again)
    assert main(["simulate", "--from", str(first / "summary.json"), "--out", str(again)]) == 0
    assert (again / "trajectory.csv").read_bytes() == (first / "trajectory.csv").read_bytes()
    # the earlier set's animation.gif is gone, the user's notes stay
    assert sorted(p.name for p in again.iterdir()) == [
        ".nhcontrol.json", "notes.md", "simulation.png", "summary.json", "trajectory.csv"]
    assert (again / "notes.md").read_text() == "mine\n"
    options = summary["run"]["options"]
    assert options["x0"] == [-0.2, 0.9, np.radians(-40)] and options["eps"] == 0.02
    assert options["tau_max"] == 30 and options["method"] == "auto"
    assert {"rtol", "atol", "max_step", "bound", "dt", "system", "seed"} <= set(options)
    assert summary["settings"]["method"] == "fast"  # what auto ran
    versions = set(summary["settings"]["versions"])
    assert {"nhcontrol", "numpy", "scipy", "control", "numba"} <= versions
    assert json.loads((again / "summary.json").read_text())["run"] == summary["run"]


def test_recorded_options_keep_an_infinite_bound_and_tuples():
    from nhcontrol.commands.simulate import _decode, _encode
    options = {"tau_max": math.inf, "x0": (0.1, -0.2, 0.3), "eps": None, "t_final": 0.5}
    record = json.loads(json.dumps(_encode(options), allow_nan=False))
    assert record["tau_max"] == "inf" and _decode(record) == options


def _as_if_a_user_and_a_gif_were_there(first, again):
    """``again``: ``first``'s set with an animation.gif of its own, plus a user's notes."""
    import shutil
    shutil.copytree(first, again)
    (again / "notes.md").write_text("mine\n")
    (again / "animation.gif").write_bytes(b"GIF89a")
    manifest = json.loads((again / ".nhcontrol.json").read_text())
    manifest["files"]["animation.gif"] = {  # as an earlier --animate run lists it
        "bytes": 6, "sha256": hashlib.sha256(b"GIF89a").hexdigest()}
    (again / ".nhcontrol.json").write_text(json.dumps(manifest))


# ---------------------------------------------------------- command-line conventions

@pytest.mark.parametrize("command, names", [
    ("simulate", ["trajectory.csv", "summary.json", "simulation.png", "animation.gif",
                  "[s]", "[m, m, deg]", "[N m]", "[-]", "in rad"]),
    ("montecarlo", ["draws.csv", "summary.json", "envelope_trajectory.png", "envelope_error.png",
                    "final_error_hist.png", "traces.npz", "[s]", "[-]", "[rad]"]),
    ("reproduce", ["fig4.png", "table2.json", "table2.md", "comparison.md", "eps_scaling.png",
                   "results.md"])])
def test_help_names_the_files_written_and_the_units(command, names, capsys):
    assert main([command, "-h"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in names:
        assert name in text, name
    assert "metrics.json" not in text and "--out DIR" in text


def test_sub_commands_share_option_names():
    from nhcontrol.cli import build_parser
    sub = build_parser()._subparsers._group_actions[0].choices
    flags = {name: {s for a in p._actions for s in a.option_strings} for name, p in sub.items()}
    for name in ("simulate", "montecarlo", "analyze", "reproduce"):
        assert "--out" in flags[name]
    for name in ("simulate", "montecarlo", "analyze"):
        assert {"--reference", "--estimator", "--uncertainty"} <= flags[name]
    both = flags["simulate"] & flags["montecarlo"]
    assert {"--seed", "--t-final", "--system", "--controller"} <= both


def test_each_command_is_listed_with_its_own_help_line(capsys):
    """``nhcontrol --help`` lists every command with the help line its module gives its
    parser, without importing the module (:data:`nhcontrol.cli.COMMANDS`)."""
    from nhcontrol.cli import COMMANDS, build_parser
    full = build_parser()._subparsers._group_actions[0]._choices_actions
    assert {a.dest: a.help for a in full} == COMMANDS
    assert main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name, help_line in COMMANDS.items():
        assert f"{name} {help_line}" in text


def test_a_command_gets_its_full_parser_and_a_typo_is_one_line(capsys):
    from nhcontrol.cli import build_parser
    sub = build_parser(("montecarlo",))._subparsers._group_actions[0].choices
    assert {a.dest for a in sub["montecarlo"]._actions} > {"n", "workers", "scheduler"}
    assert [a.dest for a in sub["simulate"]._actions] == ["help"]  # a name and a help line
    assert main(["simulat", "--t-final", "1"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'simulat'" in err and len(err.splitlines()) == 1


# ------------------------------------------------------------------ reproduce

def test_reproduce_merges_only_its_tables_and_only_keeps_the_other_group(tmp_path, monkeypatch):
    from nhcontrol.paper import reproduce as rp

    def group(name, runs):
        def write(out):
            runs.append(name)
            return [rp.write_text(f"| {name} | {len(runs)} |\n", out / f"{name}.md"),
                    rp.write_text("png", out / f"{name}.png")]
        return write

    runs = []
    monkeypatch.setattr(rp, "GROUPS", {"a": (("figa",), group("a", runs)),
                                       "b": (("figb",), group("b", runs))})
    out = tmp_path / "rep"
    rp.reproduce(out)
    (out / "notes.md").write_text("| my notes |\n")
    os.symlink(tmp_path / "elsewhere.md", out / "link.md")
    (tmp_path / "elsewhere.md").write_text("| elsewhere |\n")
    written = rp.reproduce(out, only=["figb"])
    assert runs == ["a", "b", "b"]
    results = (out / "results.md").read_text()
    assert "| a | 1 |" in results and "| b | 3 |" in results  # a kept from the first run
    assert "my notes" not in results and "elsewhere" not in results
    assert sorted(p.name for p in written) == ["a.md", "a.png", "b.md", "b.png", "results.md"]
    assert (out / "notes.md").exists() and (out / "link.md").is_symlink()
    with pytest.raises(ValueError, match="fig9"):
        rp.reproduce(out, only=["fig9"])
    with pytest.raises(ValueError, match="no figure"):
        rp.reproduce(out, only=[])


@pytest.mark.slow  # two loop variants to compile, ~18 s
def test_simulate_actuator_and_robot_flags(tmp_path):
    out = tmp_path / "lag"
    assert main(["simulate", "--actuator", "lag", "--actuator-param", "T=0.02",
                 "--t-final", "1", "--out", str(out)]) == 0
    settings = json.loads((out / "summary.json").read_text())["settings"]
    assert settings["actuator"] == "lag" and settings["actuator_params"]["T"] == 0.02
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "tau_act_r" in header  # the applied torque beside the command
    again = tmp_path / "again"
    assert main(["simulate", "--from", str(out / "summary.json"), "--out", str(again)]) == 0
    assert (again / "trajectory.csv").read_bytes() == (out / "trajectory.csv").read_bytes()
    robot = tmp_path / "robot"
    assert main(["simulate", "--robot", "turtlebot3_burger", "--t-final", "1",
                 "--out", str(robot)]) == 0
    settings = json.loads((robot / "summary.json").read_text())["settings"]
    assert settings["robot"] == "turtlebot3_burger" and settings["actuator"] == "dc_motor"



def test_a_warning_of_a_command_is_one_line(tmp_path, capsys, monkeypatch):
    """A command's warnings (here the backstepping's posture warning) print as one line
    each, not python's file, line and source line; another library's name its category."""
    import warnings

    from nhcontrol.blocks import backstepping
    from nhcontrol.cli import _one_line_warning

    monkeypatch.setitem(backstepping._WARNED, "posture", False)
    argv = ["simulate", "--reference", "posture", "--controller", "backstepping",
            "--estimator", "state", "--uncertainty", "-0.2", "--t-final", "2",
            "--out", str(tmp_path / "run")]
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(argv) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line[:40] for line in err if "warning" in line.lower()] == [
        "nhcontrol: warning: backstepping on a po"]
    assert not any(".py:" in line for line in err)
    _one_line_warning("overflow in\n  exp", RuntimeWarning, "x.py", 1)
    assert capsys.readouterr().err == "nhcontrol: warning: RuntimeWarning: overflow in exp\n"
