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
