"""Fault tests: writers killed at many points, and a catalogue of bad input.

Kills. A writing command runs in a child process (forked from this warm one,
so it does not pay the import and compile again) with the test hook
``NHCONTROL_FAULT=SIGNAL@POINT#K`` (:func:`nhcontrol.io._fault_point`): the
child sends itself SIGKILL or SIGINT the K-th time it passes POINT. Points
cover the set being opened, each file's temporary being created and renamed,
the journal, each file renamed into the folder, the manifest and the
clean-up. Killed before the journal, the output folder must show the
previous result set byte for byte; killed after it, the next run's check
(or at once, for a SIGINT) must complete the new set. The user's file must
be intact, nothing may appear beside the folder, and after the next check
nothing may stay inside it (a SIGKILLed run's locked private folder, its
journal). The slow set adds every point for both signals, Monte Carlo's
writer and kills at random times; tests/test_result_sets.py kills the
commit itself at every point, cheaply.

Bad input. Each entry must give exit status 2, exactly one line on stderr
and no traceback.
"""

import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nhcontrol import io
from nhcontrol.cli import main

SIMULATE = ["simulate", "--t-final", "0.5"]
#: simulate writes trajectory.csv, summary.json, simulation.png (atomic #1-3), the staged
#: manifest (#4) and the journal (#5); the commit renames the three in, then the manifest.
SIMULATE_POINTS = (["set:open", "commit:files", "commit:journal", "commit:manifest",
                    "commit:cleaned"] + [f"commit:replaced#{k}" for k in range(1, 4)]
                   + [f"atomic:{p}#{k}" for p in ("created", "replace") for k in range(1, 6)])
#: Points after the journal: the commit is completed (by the next run, after a SIGKILL).
COMMITTED = ("commit:journal", "commit:replaced", "commit:deleted", "commit:manifest",
             "commit:cleaned")
#: The default suite's subset (a run that reaches the commit costs a few seconds).
FAST_POINTS = [("SIGKILL", "set:open"), ("SIGKILL", "atomic:replace#2"),
               ("SIGINT", "atomic:created#1"), ("SIGKILL", "commit:replaced#2")]
NOTES = "my own notes\n"


def _child(argv, fault, log):
    # a background job (a CI runner's shell) starts with SIGINT ignored; a terminal's does not
    signal.signal(signal.SIGINT, signal.default_int_handler)
    os.environ["NHCONTROL_FAULT"] = fault
    io._FAULT_COUNTS.clear()
    with open(log, "w") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        sys.stdout = sys.stderr = f
        code = main(argv)
        f.flush()
    os._exit(code)


def _sigint_default():
    """In the child before exec: SIGINT as a terminal delivers it (Python then raises
    KeyboardInterrupt), even when the test runs as a background job with SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def killed_run(argv, fault, log, timeout=300):
    """Run the command in a forked child that kills itself at ``fault``; its exit code."""
    proc = multiprocessing.get_context("fork").Process(target=_child, args=(argv, fault, log))
    proc.start()
    proc.join(timeout)
    assert proc.exitcode is not None, f"child hung at {fault}"
    return proc.exitcode


def snapshot(folder):
    """Every file below ``folder``, relative name -> SHA-256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def visible(folder):
    """:func:`snapshot` without a run's private folder and journal (what a reader uses)."""
    return {k: v for k, v in snapshot(folder).items() if not k.startswith(".nhcontrol-")}


def inside(out):
    """Hidden entries of ``out`` other than the manifest: a run's leftovers."""
    return sorted(p.name for p in out.iterdir()
                  if p.name.startswith(".") and p.name != io.MANIFEST)


def assert_complete_set(out, users=("notes.md",)):
    """The manifest's files are there with their digests; nothing else but users' files."""
    manifest = json.loads((out / io.MANIFEST).read_text())
    snap = snapshot(out)
    for name, entry in manifest["files"].items():
        assert snap[name] == entry["sha256"], name
    assert set(snap) - set(manifest["files"]) <= {io.MANIFEST, *users}


def debris(parent, out):
    return sorted(p.name for p in parent.iterdir() if p.name != out.name)


@pytest.fixture(scope="module")
def previous_set(tmp_path_factory):
    """A simulate result set plus a user's notes.md (also warms the compiled loop)."""
    out = tmp_path_factory.mktemp("previous") / "run"
    assert main([*SIMULATE[:2], "0.6", "--out", str(out)]) == 0
    (out / "notes.md").write_text(NOTES)
    return out


def check_kill(tmp_path, previous_set, argv_tail, sig, point):
    out = tmp_path / "run"
    shutil.copytree(previous_set, out)
    before = snapshot(out)
    code = killed_run([*argv_tail, "--out", str(out)], f"{sig}@{point}", tmp_path / "log")
    log = (tmp_path / "log").read_text()
    assert code == (-signal.SIGKILL if sig == "SIGKILL" else 130), (code, log)
    committed = point.startswith(COMMITTED)
    if sig == "SIGINT":  # the set discarded, or (after the journal) the commit completed
        assert log.strip().splitlines()[-1].endswith("interrupted"), log
        assert inside(out) == []
    if not committed:
        assert visible(out) == before
    assert (out / "notes.md").read_text() == NOTES
    assert debris(tmp_path, out) == ["log"]
    io.check_out_dir(out)  # what the next run does first: complete a commit, remove leftovers
    assert inside(out) == [] and debris(tmp_path, out) == ["log"]
    if committed:
        assert snapshot(out) != before
        assert_complete_set(out)
    else:
        assert snapshot(out) == before
    assert (out / "notes.md").read_text() == NOTES


@pytest.mark.parametrize("sig, point", FAST_POINTS)
def test_killed_simulate_keeps_the_previous_set(tmp_path, previous_set, sig, point):
    check_kill(tmp_path, previous_set, SIMULATE, sig, point)


@pytest.mark.slow
@pytest.mark.parametrize("point", SIMULATE_POINTS)
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_killed_simulate_at_every_point(tmp_path, previous_set, sig, point):
    check_kill(tmp_path, previous_set, SIMULATE, sig, point)


@pytest.mark.slow
@pytest.mark.parametrize("point", ["set:open", "commit:replaced#3"]
                         + [f"atomic:replace#{k}" for k in range(1, 7)])
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_killed_montecarlo_keeps_one_seeds_files(tmp_path, sig, point):
    """The audit's case: killed during the PNGs, the files came from two seeds."""
    prev, kill = tmp_path / "seed1" / "run", tmp_path / "kill"
    mc = ["montecarlo", "--n", "2", "--t-final", "0.5", "--workers", "1", "--no-progress"]
    assert main([*mc, "--seed", "1", "--out", str(prev)]) == 0
    (prev / "notes.md").write_text(NOTES)
    kill.mkdir()
    check_kill(kill, prev, [*mc, "--seed", "2"], sig, point)
    seed = json.loads((kill / "run" / "summary.json").read_text())["settings"]["seed"]
    assert seed == (2 if point.startswith(COMMITTED) else 1)


@pytest.mark.slow
def test_kills_at_random_times(tmp_path, previous_set):
    """Twenty SIGKILLs and SIGINTs spread over a run's duration, not at chosen points."""
    out = tmp_path / "run"
    start = time.perf_counter()
    assert main([*SIMULATE, "--out", str(tmp_path / "timing")]) == 0
    duration = time.perf_counter() - start
    rng = np.random.default_rng(7)
    for k in range(20):
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(previous_set, out)
        before = snapshot(out)
        proc = multiprocessing.get_context("fork").Process(
            target=_child, args=([*SIMULATE, "--out", str(out)], "", tmp_path / "log"))
        proc.start()
        time.sleep(rng.uniform(0, 1.2 * duration))
        os.kill(proc.pid, signal.SIGKILL if k % 2 else signal.SIGINT)
        proc.join(300)
        # 1: a SIGINT before main() began (multiprocessing's bootstrap reports it)
        assert proc.exitcode in (0, 1, 130, -signal.SIGKILL), proc.exitcode
        io.check_out_dir(out)
        if snapshot(out) != before:
            assert_complete_set(out)
        assert inside(out) == [] and not [n for n in debris(tmp_path, out) if n.startswith(".")]


@pytest.mark.slow
def test_ctrl_c_on_the_real_command_line(tmp_path):
    """``python -m nhcontrol`` interrupted: one line, exit 130, no folder."""
    env = dict(os.environ, NHCONTROL_FAULT="SIGINT@atomic:created#2")
    proc = subprocess.run([sys.executable, "-m", "nhcontrol", *SIMULATE, "--out",
                           str(tmp_path / "run")], env=env, capture_output=True, text=True,
                          timeout=600, preexec_fn=_sigint_default)
    assert proc.returncode == 130, proc.stderr
    assert [ln for ln in proc.stderr.splitlines() if "compiling" not in ln] == \
        ["nhcontrol simulate: interrupted"]
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------ result sets, directly

def test_a_second_run_removes_the_first_runs_files_and_keeps_the_users(tmp_path):
    out = tmp_path / "run"
    with io.result_set(out, command="test") as rs:
        io.write_text("gif", rs.file("animation.gif"))
        io.write_text("1", rs.file("trajectory.csv"))
    (out / "notes.md").write_text(NOTES)
    (out / "mine").mkdir()
    (out / "mine" / "data.txt").write_text("x")
    os.symlink("/etc/hostname", out / "link")
    (out / ".trajectory.csv.abcd1234.csv").write_text("")  # an old version's: not provably ours
    with io.result_set(out, command="test") as rs:
        io.write_text("2", rs.file("trajectory.csv"))
    assert sorted(p.name for p in out.iterdir()) == [
        io.MANIFEST, ".trajectory.csv.abcd1234.csv", "link", "mine", "notes.md",
        "trajectory.csv"]
    assert (out / "trajectory.csv").read_text() == "2"
    assert (out / "mine" / "data.txt").read_text() == "x"
    assert os.readlink(out / "link") == "/etc/hostname"
    assert rs.paths == [out / "trajectory.csv"]
    assert_complete_set(out, users=("notes.md", "mine/data.txt", "link",
                                    ".trajectory.csv.abcd1234.csv"))
    assert debris(tmp_path, out) == []


def test_an_exception_discards_the_new_set(tmp_path):
    out = tmp_path / "run"
    with io.result_set(out) as rs:
        io.write_text("1", rs.file("a.txt"))
    with pytest.raises(RuntimeError), io.result_set(out) as rs:
        io.write_text("2", rs.file("a.txt"))
        raise RuntimeError("boom")
    assert (out / "a.txt").read_text() == "1" and debris(tmp_path, out) == []


def test_a_running_sets_temporary_is_not_removed(tmp_path):
    out = tmp_path / "run"
    with io.result_set(out) as rs:
        io.check_out_dir(out)  # another run into the same folder, meanwhile
        assert rs.dir.is_dir()
        io.write_text("1", rs.file("a.txt"))
    assert (out / "a.txt").read_text() == "1"
    with io.result_set(out) as rs:  # and once the folder exists
        io.check_out_dir(out)
        assert rs.dir.is_dir() and rs.dir.parent == out
        io.write_text("2", rs.file("a.txt"))
    assert (out / "a.txt").read_text() == "2" and inside(out) == []


def test_files_get_the_usual_permissions_without_touching_the_umask(tmp_path, monkeypatch):
    def no_umask(*_):
        raise AssertionError("os.umask changes the mask of every thread")
    mask = os.umask(0o022)
    try:
        monkeypatch.setattr(os, "umask", no_umask)
        with io.result_set(tmp_path / "run") as rs:
            path = io.write_json({"a": 1}, rs.file("r.json"))
    finally:
        monkeypatch.undo()
        os.umask(mask)
    assert (tmp_path / "run" / path.name).stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o755


# ------------------------------------------------------------------ bad input

@pytest.fixture(scope="module")
def a_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad") / "file.txt"
    path.write_text("x")
    (path.parent / "other.json").write_text('{"run": {"command": "analyze"}}')
    (path.parent / "broken.json").write_text("{")
    return path


def _parse_errors():
    return [
        ["simulate", "--x0", "1,2"], ["simulate", "--x0", "a,b,c"],
        ["simulate", "--x0", "nan,0,0"], ["simulate", "--t-final", "-2"],
        ["simulate", "--t-final", "0"], ["simulate", "--t-final", "nan"],
        ["simulate", "--t-final", "inf"], ["simulate", "--t-final", ""],
        ["simulate", "--uncertainty", "abc"], ["simulate", "--reference", "square"],
        ["simulate", "--estimator", "foo"], ["simulate", "--noise", "nan"],
        ["simulate", "--eps", "0"], ["simulate", "--eps", "-1"],
        ["simulate", "--tau-max", "0"], ["simulate", "--tau-max", "-5"],
        ["simulate", "--method", "foo"], ["simulate", "--seed", "x"],
        ["simulate", "--bogus"], ["simulate", "--out", ""], ["simulate", "--out", "/dev/null"],
        ["simulate", "--out", "."], ["simulate", "--out", "FILE"],
        ["simulate", "--out", "FILE/sub"],
        ["montecarlo", "--n", "0"], ["montecarlo", "--n", "-3"], ["montecarlo", "--n", "1.5"],
        ["montecarlo", "--chunk-size", "0"], ["montecarlo", "--workers", "0"],
        ["montecarlo", "--estimator", "ekf"], ["montecarlo", "--reference", "square"],
        ["reproduce", "--only"], ["analyze", "--eps", "nan"], ["frobnicate"]]


def _run_errors():
    return [
        ["simulate", "--noise", "0.01"], ["simulate", "--eps", "0.1"],
        ["simulate", "--xhat0", "1,1,0"], ["simulate", "--seed", "3"],
        ["simulate", "--estimator", "hgo", "--noise", "0.01", "--method", "LSODA"],
        ["simulate", "--t-final", "1e9"], ["simulate", "--t-final", "1e-300"],
        ["simulate", "--reference", "posture", "--x0", "1,1,0", "--t-final", "1"],
        ["simulate", "--from", "FILE"], ["simulate", "--from", "MISSING"],
        ["simulate", "--from", "OTHER"], ["simulate", "--from", "BROKEN"],
        ["simulate", "--from", "SUMMARY", "--t-final", "3"],
        ["simulate", "--out", "/proc/nhcontrol-test"],
        ["montecarlo", "--uncertainty", "1"], ["montecarlo", "--uncertainty", "-0.1"],
        ["montecarlo", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
        ["montecarlo", "--scheduler", "tcp://127.0.0.1:1", "--n", "2"],
        ["reproduce", "--only", "fig9"]]


def _place(argv, a_file, summary):
    names = {"FILE": a_file, "MISSING": a_file.parent / "missing.json",
             "OTHER": a_file.parent / "other.json", "BROKEN": a_file.parent / "broken.json",
             "SUMMARY": summary, "FILE/sub": a_file / "sub"}
    return [str(names.get(a, a)) for a in argv]


@pytest.mark.parametrize("argv", _parse_errors() + _run_errors(), ids=" ".join)
def test_bad_input_is_one_line_exit_2_no_traceback(argv, a_file, previous_set, capsys,
                                                    tmp_path, monkeypatch):
    from nhcontrol.commands import montecarlo as mc_command
    monkeypatch.setattr(mc_command, "SCHEDULER_TIMEOUT", 0.5)
    argv = _place(argv, a_file, previous_set / "summary.json")
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    code = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "compiling the closed loop" not in ln]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written, no debris
