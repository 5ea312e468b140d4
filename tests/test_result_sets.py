"""Result sets never delete, move or replace what nhcontrol did not write (issue #27).

The rule (:mod:`nhcontrol.io`): a file of ``DIR`` is replaced or removed only
if the previous manifest proves it by its SHA-256, it is a regular file and
it is on the file system of ``DIR``. Everything else stays: foreign files,
edited results, directories, links, mount points, files arriving during
the run. Where that makes the new set impossible, the run refuses before any
work. These tests call :mod:`nhcontrol.io` directly (cheap); the few command
lines stop at the argument check or before the simulation, except one.
"""

import hashlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys

import pytest

from nhcontrol import io
from nhcontrol.cli import main

NOTES = "my own notes\n"


def write_set(out, files, **kw):
    """A result set of text files ``name -> text``; the set's final paths."""
    with io.result_set(out, command="test", **kw) as rs:
        for name, text in files.items():
            io.write_text(text, rs.file(name))
    return rs.paths


def sha(data) -> str:
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def tree(folder):
    """Every entry below ``folder``: relative name -> file content, link target or '/'."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder)
            if os.path.islink(path):
                out[rel] = "-> " + os.readlink(path)
            elif os.path.isdir(path):
                out[rel] = "/"
            else:
                with open(path, "rb") as f:
                    out[rel] = f.read()
    return out


def manifest(out):
    return json.loads((out / io.MANIFEST).read_text())


def hidden(out):
    """Hidden entries of ``out`` other than the manifest: debris."""
    return sorted(p.name for p in out.iterdir()
                  if p.name.startswith(".") and p.name != io.MANIFEST)


def stderr_lines(capsys):
    """What a command printed on stderr, without the note that kernels are compiling."""
    return [ln for ln in capsys.readouterr().err.splitlines() if "compiling" not in ln]


def one_line_error(excinfo, *words):
    text = str(excinfo.value)
    assert "\n" not in text, text
    for w in words:
        assert w in text, text


@pytest.fixture
def tmpfs(tmp_path):
    """``mount(path)`` mounts a small tmpfs at ``path`` (root only); all unmounted after."""
    def mount(path):
        path.mkdir(parents=True, exist_ok=True)
        try:
            proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "nhcontrol-test",
                                   str(path)], capture_output=True, text=True)
        except FileNotFoundError:
            pytest.skip("cannot mount a tmpfs here: no mount command")
        if proc.returncode:
            pytest.skip("cannot mount a tmpfs here (needs root): " + proc.stderr.strip())
        return path
    yield mount
    with open("/proc/self/mounts") as f:
        points = [line.split()[1].encode().decode("unicode_escape") for line in f]
    for point in sorted((p for p in points if p.startswith(str(tmp_path) + "/")), reverse=True):
        subprocess.run(["umount", "-l", point], capture_output=True)


# ------------------------------------------------------- what the audit reported

def test_a_foreign_manifest_deletes_nothing(tmp_path):
    """A manifest copied from elsewhere (or crafted) listing a user's file and folder."""
    out = tmp_path / "run"
    (out / "data").mkdir(parents=True)
    (out / "thesis.tex").write_text("my thesis\n")
    (out / "data" / "a.csv").write_text("1,2\n")
    (tmp_path / "victim.txt").write_text("outside\n")
    (out / io.MANIFEST).write_text(json.dumps({"files": {
        "thesis.tex": {"bytes": 10, "sha256": sha("another thesis\n")},
        "data": {"bytes": 0, "sha256": sha("")},
        "data/a.csv": {"bytes": 4, "sha256": sha("1,2\n")},
        "../victim.txt": {"bytes": 8, "sha256": sha("outside\n")},
        "notes": "not an entry"}}))
    before = tree(out)
    write_set(out, {"trajectory.csv": "1"})
    after = tree(out)
    for name in ("thesis.tex", "data", "data/a.csv"):
        assert after[name] == before[name], name
    assert (tmp_path / "victim.txt").read_text() == "outside\n"
    assert set(manifest(out)["files"]) == {"trajectory.csv"}


def test_an_edited_result_that_the_new_run_does_not_write_is_kept(tmp_path):
    """The user edited an earlier run's animation.gif; the next run has no --animate."""
    out = tmp_path / "run"
    write_set(out, {"trajectory.csv": "1", "animation.gif": "GIF89a"})
    (out / "animation.gif").write_text("GIF89a, edited by hand")
    write_set(out, {"trajectory.csv": "2"})
    assert (out / "animation.gif").read_text() == "GIF89a, edited by hand"
    assert set(manifest(out)["files"]) == {"trajectory.csv"}  # no longer the set's


def test_an_edited_result_that_the_new_run_writes_is_refused_before_the_work(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"summary.json": "{}", "trajectory.csv": "1"})
    (out / "summary.json").write_text('{"edited": true}')
    before = tree(out)
    worked = []
    with pytest.raises(ValueError) as excinfo, io.result_set(
            out, command="test", names=["trajectory.csv", "summary.json"]) as rs:
        worked.append(rs)
    one_line_error(excinfo, "summary.json", str(out))
    assert worked == [] and tree(out) == before


def test_a_users_file_with_a_result_name_is_refused_when_written(tmp_path):
    """An undeclared name is checked when :meth:`ResultSet.file` names it."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "extra.csv").write_text("mine\n")
    with pytest.raises(ValueError) as excinfo, io.result_set(out, command="test") as rs:
        rs.file("extra.csv")
    one_line_error(excinfo, "extra.csv")
    assert (out / "extra.csv").read_text() == "mine\n" and hidden(out) == []


@pytest.mark.parametrize("kind", ["fifo", "link"])
def test_a_manifest_that_is_not_a_file_is_refused_without_reading_it(tmp_path, kind):
    """A FIFO blocks a plain read; a link points anywhere (here: a manifest proving a user's file).

    The check runs in a thread, so that a regression fails the test instead of hanging it.
    """
    import threading
    out = tmp_path / "run"
    out.mkdir()
    (out / "thesis.tex").write_text("my thesis\n")
    if kind == "fifo":
        os.mkfifo(out / io.MANIFEST)
    else:
        (tmp_path / "elsewhere.json").write_text(json.dumps({"files": {
            "thesis.tex": {"bytes": 10, "sha256": sha("my thesis\n")}}}))
        os.symlink(tmp_path / "elsewhere.json", out / io.MANIFEST)
    outcome = []

    def check():
        try:
            outcome.append(io.read_manifest(out))
            with io.result_set(out, names=["a.txt"]) as rs:
                io.write_text("1", rs.file("a.txt"))
        except ValueError as exc:
            outcome.append(exc)
    worker = threading.Thread(target=check, daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive() and kind == "fifo":  # release the blocked reader
        os.close(os.open(out / io.MANIFEST, os.O_WRONLY | os.O_NONBLOCK))
        worker.join(10)
    assert outcome and outcome[0] == {}, outcome
    assert len(outcome) == 2 and isinstance(outcome[1], ValueError), outcome
    assert "\n" not in str(outcome[1]) and io.MANIFEST in str(outcome[1])
    assert (out / "thesis.tex").read_text() == "my thesis\n"


def test_a_journal_nhcontrol_did_not_write_is_one_line(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    (out / io.JOURNAL).write_text(json.dumps({"tmp": "../..", "replace": {}, "delete": {}}))
    with pytest.raises(ValueError) as excinfo:
        io.check_out_dir(out)
    one_line_error(excinfo, io.JOURNAL)
    assert (out / "a.txt").read_text() == "1"


def test_a_users_directory_named_like_a_result_is_refused_before_the_work(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"summary.json": "{}"})
    (out / "summary.json").unlink()
    (out / "summary.json").mkdir()
    (out / "summary.json" / "mine.txt").write_text(NOTES)
    before = tree(out)
    with pytest.raises(ValueError) as excinfo, io.result_set(out, names=["summary.json"]):
        pass
    one_line_error(excinfo, "summary.json", "directory")
    assert tree(out) == before


def test_a_users_directory_named_like_an_old_result_is_kept(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"summary.json": "{}", "a.txt": "1"})
    (out / "summary.json").unlink()
    (out / "summary.json").mkdir()
    (out / "summary.json" / "mine.txt").write_text(NOTES)
    write_set(out, {"a.txt": "2"})
    assert (out / "summary.json" / "mine.txt").read_text() == NOTES


def test_a_symlink_named_like_a_result_is_refused_and_its_target_untouched(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"summary.json": "{}"})
    (tmp_path / "elsewhere.json").write_text("{}")  # the very content the manifest lists
    (out / "summary.json").unlink()
    os.symlink(tmp_path / "elsewhere.json", out / "summary.json")
    with pytest.raises(ValueError) as excinfo:
        write_set(out, {"summary.json": "{}"}, names=["summary.json"])
    one_line_error(excinfo, "summary.json")
    assert os.readlink(out / "summary.json") == str(tmp_path / "elsewhere.json")
    assert (tmp_path / "elsewhere.json").read_text() == "{}"


def test_a_file_system_mounted_inside_the_folder_keeps_its_files(tmp_path, tmpfs):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    mnt = tmpfs(out / "mnt")
    (mnt / "usb.txt").write_text("on the stick\n")
    write_set(out, {"a.txt": "2"})
    write_set(out, {"a.txt": "3"})
    assert os.path.ismount(mnt) and (mnt / "usb.txt").read_text() == "on the stick\n"
    assert (out / "a.txt").read_text() == "3" and hidden(out) == []


def test_a_mount_point_as_the_output_directory_takes_the_set(tmp_path, tmpfs):
    out = tmpfs(tmp_path / "run")
    write_set(out, {"a.txt": "1", "b.txt": "1"})
    (out / "notes.md").write_text(NOTES)
    paths = write_set(out, {"a.txt": "2"})
    assert os.path.ismount(out) and paths == [out / "a.txt"]
    assert sorted(p.name for p in out.iterdir()) == [io.MANIFEST, "a.txt", "notes.md"]
    assert (out / "a.txt").read_text() == "2" and (out / "notes.md").read_text() == NOTES
    assert os.listdir(tmp_path) == ["run"]


def test_files_arriving_during_the_commit_are_kept(tmp_path, monkeypatch):
    """A user's program saves a file into DIR at every step of the commit."""
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1", "b.txt": "1"})
    arrived = []

    def arrive(point):
        if point.startswith("commit:") and out.is_dir():
            name = f"arrived-{len(arrived)}.txt"
            (out / name).write_text(point)
            arrived.append(name)
    monkeypatch.setattr(io, "_fault_point", arrive)
    write_set(out, {"a.txt": "2"})
    assert len(arrived) >= 3
    assert all((out / name).exists() for name in arrived), sorted(os.listdir(out))
    assert (out / "a.txt").read_text() == "2" and not (out / "b.txt").exists()


def test_a_result_name_saved_by_the_user_during_the_run_is_kept(tmp_path):
    """Checked again at the commit: the run is refused and its files dropped."""
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    with pytest.raises(ValueError) as excinfo, io.result_set(out, names=["a.txt"]) as rs:
        io.write_text("2", rs.file("a.txt"))
        (out / "a.txt").write_text("saved meanwhile\n")
    one_line_error(excinfo, "a.txt", "changed since")
    assert (out / "a.txt").read_text() == "saved meanwhile\n" and hidden(out) == []


def test_a_result_name_saved_by_the_user_within_the_commit_is_kept(tmp_path, monkeypatch):
    """Checked just before each rename: that file stays the user's, the set goes without it."""
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1", "b.txt": "1"})

    def save(point):
        if point == "commit:journal":
            (out / "b.txt").write_text("saved meanwhile\n")
    monkeypatch.setattr(io, "_fault_point", save)
    with pytest.warns(UserWarning, match="b.txt"):
        paths = write_set(out, {"a.txt": "2", "b.txt": "2"})
    assert paths == [out / "a.txt"] and set(manifest(out)["files"]) == {"a.txt"}
    assert (out / "a.txt").read_text() == "2"
    assert (out / "b.txt").read_text() == "saved meanwhile\n" and hidden(out) == []


def test_two_result_sets_in_sequence_into_one_folder(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1", "b.txt": "1", "c.txt": "1"})
    (out / "notes.md").write_text(NOTES)
    write_set(out, {"a.txt": "2", "b.txt": "2"})
    write_set(out, {"a.txt": "3"}, keep=["b.txt"])
    assert {n: (out / n).read_text() for n in os.listdir(out) if not n.startswith(".")} == {
        "a.txt": "3", "b.txt": "2", "notes.md": NOTES}
    files = manifest(out)["files"]
    assert set(files) == {"a.txt", "b.txt"} and files["b.txt"]["sha256"] == sha("2")
    assert hidden(out) == [] and os.listdir(tmp_path) == ["run"]


def test_two_overlapping_result_sets_into_one_folder(tmp_path):
    """A opens, B opens and commits, A commits: A's check trusts B's manifest."""
    out = tmp_path / "run"
    write_set(out, {"a.txt": "0", "old.txt": "0"})
    with io.result_set(out, names=["a.txt"]) as first:
        io.write_text("A", first.file("a.txt"))
        write_set(out, {"a.txt": "B", "b.txt": "B"})
    assert {n: (out / n).read_text() for n in os.listdir(out) if not n.startswith(".")} == {
        "a.txt": "A"}
    assert set(manifest(out)["files"]) == {"a.txt"} and hidden(out) == []


def test_an_exception_changes_nothing_and_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    before = tree(out)
    with pytest.raises(RuntimeError), io.result_set(out) as rs:
        io.write_text("2", rs.file("a.txt"))
        raise RuntimeError("boom")
    assert tree(out) == before and os.listdir(tmp_path) == ["run"]


# ----------------------------------------------------------- kills in the commit

def _child(out, files, fault):
    signal.signal(signal.SIGINT, signal.default_int_handler)
    os.environ["NHCONTROL_FAULT"] = fault
    io._FAULT_COUNTS.clear()
    try:
        write_set(out, files)
    except KeyboardInterrupt:
        os._exit(130)
    os._exit(0)


def killed_set(out, files, fault):
    """Write a set in a forked child that signals itself at ``fault``; its exit code."""
    proc = multiprocessing.get_context("fork").Process(target=_child, args=(out, files, fault))
    proc.start()
    proc.join(60)
    return proc.exitcode


def previous(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1", "b.txt": "1", "c.txt": "1"})
    (out / "notes.md").write_text(NOTES)
    return out


NEW = {"a.txt": "2", "b.txt": "2"}


#: The commit's points after its journal, in order (NEW renames two files, removes one).
AFTER_JOURNAL = ["commit:journal", "commit:replaced#1", "commit:replaced#2", "commit:deleted",
                 "commit:manifest", "commit:cleaned"]
#: Before it: NEW's two files are atomic #1-2, the staged manifest #3, the journal #4.
BEFORE_JOURNAL = ["set:open", "atomic:created#1", "atomic:replace#2", "atomic:replace#3",
                  "atomic:replace#4", "commit:files"]


def test_a_killed_commit_shows_a_mixture_under_the_journal(tmp_path):
    out = previous(tmp_path)
    assert killed_set(out, NEW, "SIGKILL@commit:replaced#1") == -signal.SIGKILL
    assert (out / "a.txt").read_text() == "2" and (out / "b.txt").read_text() == "1"
    assert (out / io.JOURNAL).is_file() and set(manifest(out)["files"]) == {"a.txt", "b.txt",
                                                                          "c.txt"}


@pytest.mark.parametrize("point", AFTER_JOURNAL)
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_a_commit_stopped_after_its_journal_is_completed(tmp_path, sig, point):
    """SIGINT: at once (exit 130); SIGKILL: by the next run's check."""
    out = previous(tmp_path)
    assert killed_set(out, NEW, f"{sig}@{point}") == (130 if sig == "SIGINT" else -signal.SIGKILL)
    if sig == "SIGINT":
        assert hidden(out) == []
    io.check_out_dir(out)  # what the next run does first
    assert {n: (out / n).read_text() for n in os.listdir(out) if not n.startswith(".")} == {
        "a.txt": "2", "b.txt": "2", "notes.md": NOTES}
    files = manifest(out)["files"]
    assert {n: e["sha256"] for n, e in files.items()} == {n: sha(t) for n, t in NEW.items()}
    assert hidden(out) == [] and os.listdir(tmp_path) == ["run"]


def test_a_roll_forward_keeps_what_the_user_wrote_after_the_kill(tmp_path):
    out = previous(tmp_path)
    assert killed_set(out, NEW, "SIGKILL@commit:journal") == -signal.SIGKILL
    (out / "b.txt").write_text("mine now\n")
    (out / "c.txt").write_text("mine too\n")
    with pytest.warns(UserWarning, match="b.txt"):
        io.check_out_dir(out)
    assert (out / "a.txt").read_text() == "2"
    assert (out / "b.txt").read_text() == "mine now\n"
    assert (out / "c.txt").read_text() == "mine too\n"
    assert set(manifest(out)["files"]) == {"a.txt"} and hidden(out) == []


@pytest.mark.parametrize("point", BEFORE_JOURNAL)
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_a_run_stopped_before_its_journal_changes_nothing(tmp_path, sig, point):
    out = previous(tmp_path)
    before = tree(out)
    assert killed_set(out, NEW, f"{sig}@{point}") == (130 if sig == "SIGINT" else -signal.SIGKILL)
    visible = {k: v for k, v in tree(out).items() if not k.startswith(".nhcontrol-")}
    assert visible == before
    io.check_out_dir(out)
    assert tree(out) == before and os.listdir(tmp_path) == ["run"]


def test_a_first_run_killed_leaves_no_folder_once_checked(tmp_path):
    out = tmp_path / "x" / "run"
    assert killed_set(out, NEW, "SIGKILL@commit:files") == -signal.SIGKILL
    assert not (tmp_path / "x").exists()
    io.check_out_dir(out)
    assert os.listdir(tmp_path) == []


# --------------------------------------------------- what an older version left

def test_a_set_taken_out_by_the_old_fallback_swap_is_put_back(tmp_path):
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    before = tree(out)
    os.rename(out, tmp_path / ".run.nhcontrol-old-00000000")  # killed between its two renames
    (tmp_path / ".run.nhcontrol-tmp-00000000").mkdir()
    io.check_out_dir(out)
    assert tree(out) == before and os.listdir(tmp_path) == ["run"]


def test_an_old_versions_leftover_loses_no_users_file(tmp_path, tmpfs):
    """The old swap left the previous set beside DIR: the user's originals, a moved mount."""
    out = tmp_path / "run"
    write_set(out, {"a.txt": "1"})
    (out / "notes.md").write_text(NOTES)
    old = tmp_path / ".run.nhcontrol-old-abcd1234"
    (old / "sub").mkdir(parents=True)
    os.link(out / "notes.md", old / "notes.md")                   # carried by a hard link
    (old / "sub" / "copy.txt").write_text("copied\n")              # carried by a copy
    (out / "sub").mkdir()
    (out / "sub" / "copy.txt").write_text("copied\n")
    (old / "only-here.txt").write_text("the user's only copy\n")  # deleted from DIR since
    (old / "a.txt").write_text("0")                               # the previous set's file
    (old / io.MANIFEST).write_text(json.dumps({"files": {"a.txt": {"bytes": 1,
                                                                    "sha256": sha("0")}}}))
    usb = tmpfs(old / "mnt")
    (usb / "usb.txt").write_text("on the stick\n")
    with pytest.warns(UserWarning, match="nhcontrol-old-abcd1234"):
        io.check_out_dir(out)
    assert (old / "only-here.txt").read_text() == "the user's only copy\n"
    assert os.path.ismount(usb) and (usb / "usb.txt").read_text() == "on the stick\n"
    assert not (old / "notes.md").exists() and not (old / "a.txt").exists()
    assert not (old / "sub").exists()
    assert (out / "notes.md").read_text() == NOTES


# ---------------------------------------------------------- the output folder

def test_check_out_dir_creates_nothing(tmp_path):
    out = tmp_path / "X" / "y" / "z"
    assert io.check_out_dir(out) == out
    assert os.listdir(tmp_path) == []
    with pytest.raises(RuntimeError), io.result_set(out) as rs:
        io.write_text("1", rs.file("a.txt"))
        raise RuntimeError("the run failed")
    assert os.listdir(tmp_path) == []
    write_set(out, {"a.txt": "1"})
    assert (out / "a.txt").read_text() == "1" and os.listdir(tmp_path) == ["X"]


def _bad_names(tmp_path):
    os.symlink("loop", tmp_path / "loop")
    return {"too long": tmp_path / ("x" * 256), "not UTF-8": tmp_path / os.fsdecode(b"run\xff"),
            "symlink loop": tmp_path / "loop", "below a loop": tmp_path / "loop" / "run"}


def test_bad_output_names_are_one_line_before_any_work(tmp_path):
    for why, path in _bad_names(tmp_path).items():
        with pytest.raises(ValueError) as excinfo:
            io.check_out_dir(path)
        one_line_error(excinfo)
        with pytest.raises(ValueError), io.result_set(path):
            raise AssertionError(f"{why}: the set opened")
    assert os.listdir(tmp_path) == ["loop"]


def test_bad_output_names_on_the_command_line(tmp_path, capsys):
    cases = [["--out", str(p)] for p in _bad_names(tmp_path).values()]
    cases.append(["--out", str(tmp_path / "X" / "y" / "z"), "--t-final", "-2"])
    for argv in cases:
        assert main(["simulate", "--t-final", "0.5", *argv]) == 2, argv
        err = stderr_lines(capsys)
        assert len(err) == 1 and err[0].startswith("nhcontrol simulate: error: "), err
    assert os.listdir(tmp_path) == ["loop"]


# ------------------------------------------------- every writer declares its names

@pytest.fixture
def no_work(monkeypatch):
    """The computations of the writers fail the test if they start."""
    def work(*args, **kwargs):
        raise AssertionError("the work began before the output folder was checked")
    monkeypatch.setattr(sys.modules["nhcontrol.simulate"], "simulate", work)
    monkeypatch.setattr(sys.modules["nhcontrol.montecarlo"], "_study", work)
    from nhcontrol.paper import reproduce as rp
    monkeypatch.setattr(rp, "GROUPS", {g: (figs, work) for g, (figs, _) in rp.GROUPS.items()})


def _occupied(tmp_path, name):
    out = tmp_path / "run"
    (out / name).mkdir(parents=True)
    (out / name / "mine.txt").write_text(NOTES)
    return out


@pytest.mark.parametrize("argv, name", [
    (["simulate"], "summary.json"), (["simulate"], "simulation.png"),
    (["simulate", "--animate"], "animation.gif"),
    (["montecarlo", "--n", "2"], "final_error_hist.png"),
    (["montecarlo", "--n", "2", "--traces"], "traces.npz"),
    (["reproduce", "--only", "fig4"], "table2.md"),
    (["reproduce", "--only", "fig2"], "fig3_circle_sigma0.0001.png"),
    (["reproduce"], "results.md")])
def test_a_command_refuses_before_its_work(tmp_path, capsys, no_work, argv, name):
    out = _occupied(tmp_path, name)
    assert main([*argv, "--out", str(out)]) == 2
    err = stderr_lines(capsys)
    assert len(err) == 1 and name in err[0] and "is a directory" in err[0], err
    assert sorted(os.listdir(out)) == [name]


def test_simulate_without_animate_keeps_a_users_animation(tmp_path, capsys, no_work):
    """--animate not given: animation.gif is not the run's; the check does not refuse."""
    out = _occupied(tmp_path, "animation.gif")
    with pytest.raises(AssertionError, match="work began"):
        main(["simulate", "--out", str(out)])


def test_simulate_into_a_mount_point_with_a_mount_and_a_foreign_manifest(tmp_path, tmpfs):
    """The one real run: the whole command as a user types it."""
    out = tmpfs(tmp_path / "run")
    usb = tmpfs(out / "mnt")
    (usb / "usb.txt").write_text("on the stick\n")
    (out / "thesis.tex").write_text("my thesis\n")
    (out / io.MANIFEST).write_text(json.dumps({"files": {"thesis.tex": {}, "mnt": {}}}))
    assert main(["simulate", "--t-final", "0.5", "--out", str(out)]) == 0
    assert os.path.ismount(out) and os.path.ismount(usb)
    assert (usb / "usb.txt").read_text() == "on the stick\n"
    assert (out / "thesis.tex").read_text() == "my thesis\n"
    assert set(manifest(out)["files"]) == {"trajectory.csv", "summary.json", "simulation.png"}
    assert hidden(out) == []


def test_reproduce_declares_the_comparison_figures_it_draws(monkeypatch):
    from nhcontrol.paper import comparison
    from nhcontrol.paper import reproduce as rp

    class AnyRun(dict):
        def __missing__(self, key):
            return None
    monkeypatch.setattr(comparison, "tracking_figure", lambda pair, title: None)
    monkeypatch.setattr(comparison, "posture_figure", lambda pair, title: None)
    drawn = {f"{name}.png" for name in comparison._figures(AnyRun())}
    assert drawn == {n for n in rp._FILES["comparison"] if n.endswith(".png")}


def test_reproduce_gathers_only_the_tables_the_manifest_proves(tmp_path):
    """A crafted manifest cannot pull a user's text into results.md: its groups keep only
    the files whose SHA-256 it gives (issue #27)."""
    import hashlib

    from nhcontrol.paper.reproduce import _previous_groups
    out = tmp_path / "run"
    out.mkdir()
    (out / "table2.md").write_text("| a table |\n")
    (out / "secret.md").write_text("a user's private text\n")
    digest = hashlib.sha256(b"| a table |\n").hexdigest()
    manifest = {"command": "reproduce", "groups": {"outputfeedback": ["table2.md", "secret.md"]},
                "files": {"table2.md": {"bytes": 12, "sha256": digest},
                          "secret.md": {"bytes": 22, "sha256": "0" * 64}}}
    (out / io.MANIFEST).write_text(json.dumps(manifest))
    assert _previous_groups(out) == {"outputfeedback": ["table2.md"]}
