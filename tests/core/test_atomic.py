"""Atomic writes: the temporary files of interrupted writes are removed by the next write."""

import os
import subprocess
import sys
import time

import pytest

from eventpose import atomic
from eventpose.atomic import atomic_path, atomic_write_text, remove_stale_temporaries


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_killed_write_leaves_a_temporary_that_the_next_write_removes(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "_swept", set())
    host = atomic._HOST
    dead = tmp_path / f".last.pt.{_dead_pid()}-{host}.k3j2h1g0.tmp"  # a writer killed mid-write
    live = tmp_path / f".best.pt.{os.getpid()}-{host}.a1b2c3d4.tmp"  # a write still going on
    elsewhere = tmp_path / ".metrics.csv.4242-0123abcd.x9y8z7w6.tmp"  # another host's, cannot tell: by age
    legacy_old = tmp_path / ".events.txt.tmp-4242-deadbeef"  # text.py's older naming
    legacy_young = tmp_path / ".config.toml.ab12cd34.tmp"  # mkstemp's older naming, recent
    unrelated = tmp_path / ".notes.tmp.txt"
    for p in (dead, live, elsewhere, legacy_old, legacy_young, unrelated):
        p.write_bytes(b"partial")
    old = time.time() - 2 * atomic.STALE_TEMPORARY_AGE_S
    for p in (elsewhere, legacy_old, unrelated):
        os.utime(p, (old, old))
    atomic_write_text(tmp_path / "a.txt", "new\n")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["a.txt", live.name, legacy_young.name, unrelated.name])
    assert remove_stale_temporaries(tmp_path) == []  # nothing more to take


def test_the_temporary_is_named_for_its_writer_and_removed_on_error(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "x.bin") as tmp:
            assert tmp.name.startswith(f".x.bin.{os.getpid()}-{atomic._HOST}.") and tmp.name.endswith(".tmp")
            tmp.write_bytes(b"half")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_errors_name_the_file_being_written_not_the_temporary(tmp_path, monkeypatch):

    (tmp_path / "eval").write_text("a file where the output folder should be")
    with pytest.raises(NotADirectoryError) as err:
        atomic_write_text(tmp_path / "eval" / "table.md", "x")
    assert err.value.filename == str(tmp_path / "eval") and err.value.strerror == "is a file, not a folder"
    (tmp_path / "out.txt").mkdir()
    with pytest.raises(IsADirectoryError) as err:
        atomic_write_text(tmp_path / "out.txt", "x")
    assert err.value.filename == str(tmp_path / "out.txt")

    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".x.txt.123-abc.q1w2e3.tmp"))

    monkeypatch.setattr(atomic.tempfile, "mkstemp", refused)
    with pytest.raises(PermissionError) as err:
        atomic_write_text(tmp_path / "x.txt", "x")
    assert err.value.filename == str(tmp_path / "x.txt")


def test_cli_output_errors_and_a_closed_pipe_are_one_line_or_quiet(tmp_path, capsys, monkeypatch):
    import eventpose.cli as cli

    loop = tmp_path / "loop"
    os.symlink(loop, loop)
    for argv, name in ((["score", str(loop), "--groundtruth", str(loop)], str(loop)),
                       (["images", str(loop), "--out", str(tmp_path / "x.npz")], str(loop))):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and name in err[0], err

    def floods(args):
        raise BrokenPipeError(32, "Broken pipe")  # as print() into a closed | head does

    monkeypatch.setitem(cli.COMMANDS, "models", (cli.add_models, floods))
    assert cli.main(["models"]) == 0
    assert capsys.readouterr().err == ""


def test_an_atomic_folder_appears_whole_refuses_a_full_target_and_replaces_it_whole(tmp_path, monkeypatch):
    from eventpose.atomic import atomic_folder, check_output
    from eventpose.errors import InputError

    out = tmp_path / "out"
    with atomic_folder(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(f".out.{os.getpid()}-{atomic._HOST}.")
        assert not out.exists()  # nothing there until it is complete
        (tmp / "a.txt").write_text("1")
        (tmp / "old.png").write_text("p")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "old.png"]
    with pytest.raises(InputError, match=r"out: holds a.txt, old.png already: give --force"):
        with atomic_folder(out):
            pytest.fail("a full target is refused before anything is written")
    with pytest.raises(RuntimeError):
        with atomic_folder(out, force=True) as tmp:
            (tmp / "a.txt").write_text("half")
            raise RuntimeError("killed")
    assert (out / "a.txt").read_text() == "1" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with atomic_folder(out, force=True) as tmp:
        (tmp / "a.txt").write_text("2")
    assert [p.name for p in out.iterdir()] == ["a.txt"] and (out / "a.txt").read_text() == "2"  # old.png gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    (tmp_path / "empty").mkdir()
    with atomic_folder(tmp_path / "empty") as tmp:  # an empty folder is no output to refuse
        (tmp / "x").write_text("x")
    assert (tmp_path / "empty" / "x").is_file()
    # files: one that exists is refused, a name that is a folder always
    (tmp_path / "f.npz").write_text("mine")
    with pytest.raises(InputError, match="f.npz: exists already: give --force"):
        check_output(tmp_path / "f.npz", kind="file")
    check_output(tmp_path / "f.npz", kind="file", force=True)
    for name in (f"{tmp_path / 'new'}/", str(out)):
        with pytest.raises(InputError, match="is a folder: name the file to write"):
            check_output(name, kind="file", force=True)
    monkeypatch.chdir(out)
    for name in (".", str(tmp_path)):  # --force never removes the working folder
        with pytest.raises(InputError, match="holds the working folder"):
            check_output(name, force=True)


def test_a_killed_folder_write_is_swept_by_the_next(tmp_path, monkeypatch):
    from eventpose.atomic import atomic_folder

    monkeypatch.setattr(atomic, "_swept", set())
    dead = tmp_path / f".out.{_dead_pid()}-{atomic._HOST}.k3j2h1g0.tmp"
    dead.mkdir()
    (dead / "events.txt").write_text("partial")
    with atomic_folder(tmp_path / "other") as tmp:
        (tmp / "x").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other"]


# ------------------------------------------------------------------------------ a full disk
def test_a_write_that_finds_no_room_names_the_file_and_keeps_the_old_one(tmp_path, capsys, monkeypatch):
    """ENOSPC, EFBIG (``ulimit -f``) or EDQUOT inside an atomic write, as an OSError, as the
    RuntimeError torch raises after the file object's OSError, or as HDF5's text: one
    NoSpaceError naming the file being written; the old file is left whole, no temporary."""
    import errno

    from eventpose.atomic import NoSpaceError, atomic_folder
    from eventpose.cli import main

    target = tmp_path / "last.pt"
    target.write_bytes(b"the old checkpoint")

    def torch_like():
        try:
            raise OSError(errno.EFBIG, "File too large")
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 576 vs 534") from None

    failures = [lambda: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")), torch_like,
                lambda: (_ for _ in ()).throw(RuntimeError("Can't write data (file write failed: errno = 122, x)"))]
    for fail in failures:
        with pytest.raises(NoSpaceError) as err, atomic_path(target) as tmp:
            tmp.write_bytes(b"half a new one")
            fail()
        assert err.value.filename == str(target) and str(err.value).startswith(
            f"no space left on device while writing {target}")
        assert target.read_bytes() == b"the old checkpoint" and os.listdir(tmp_path) == ["last.pt"]
    # other errors are what they were
    with pytest.raises(RuntimeError, match="unexpected pos"), atomic_path(target):
        raise RuntimeError("unexpected pos 576 vs 534")
    # a folder written whole: the entry that found no room, inside the output folder
    with pytest.raises(NoSpaceError, match=f"while writing {tmp_path / 'out' / 'events.txt'}"), \
            atomic_folder(tmp_path / "out") as tmp:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp / "events.txt"))
    assert not (tmp_path / "out").exists()
    # the CLI's line, from a write that found no room anywhere in a command
    from eventpose import cli

    def full(args):
        with atomic_path(tmp_path / "table.md"):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setitem(cli.COMMANDS, "configs", (cli.COMMANDS["configs"][0], full))
    assert main(["configs"]) == 2
    assert capsys.readouterr().err == f"eventpose: error: no space left on device while writing {tmp_path / 'table.md'}\n"


# ------------------------------------------------------------------------- symbolic link loops
def test_a_symbolic_link_loop_is_named_as_one_at_every_path_check(tmp_path, capsys, tiny_sequence):
    """``ln -s a b; ln -s b a``: os.stat says ELOOP where exists() says False. As an input, an
    output, a run folder or a checkpoint, and a path beyond the loop: one line
    "PATH: a symbolic link loop" (they were "no such sequence folder", "File exists", "is a
    file, not a folder", a RuntimeError from resolve(), an OSError quoted inside another line)."""
    from eventpose.atomic import check_output, refuse_link_loop
    from eventpose.cli import main
    from eventpose.errors import InputError
    from eventpose.io import write_sequence

    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    seq = tmp_path / "seq"
    write_sequence(seq, tiny_sequence, write_header=True)
    for check in (lambda: refuse_link_loop(None, "-", seq, a), lambda: check_output(a),
                  lambda: check_output(a, kind="file"), lambda: atomic_path(a).__enter__()):
        with pytest.raises(InputError, match=f"^{a}: a symbolic link loop$"):
            check()
    refuse_link_loop(seq, tmp_path / "missing", None)  # nothing to say
    cases = [(["inspect", str(a)], a), (["inspect", str(a / "inside")], a / "inside"),
             (["convert", str(seq), "--out", str(a)], a), (["convert", str(a), "--out", str(tmp_path / "x.h5")], a),
             (["train", "--data", str(a), "--out", str(tmp_path / "run")], a),
             (["train", "--data", str(seq), "--out", str(a), "--epochs", "1"], a),
             (["evaluate", str(a), "--data", str(seq)], a), (["export", str(a), "--out", str(tmp_path / "e.onnx")], a)]
    for argv, named in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.endswith(f"eventpose: error: {named}: a symbolic link loop\n") and err.count("error") == 1, (argv, err)
    assert sorted(os.listdir(tmp_path)) == ["a", "b", "seq"]  # nothing written
