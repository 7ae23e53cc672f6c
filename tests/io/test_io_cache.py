"""The binary event cache: written on first read, memory-mapped after, invalidated, atomic."""

import json
import os
import zipfile

import numpy as np
import pytest

from eventpose.io import cache, ecd, read_sequence

EVENTS = "0.000000000 33 39 1\n0.000011001 158 145 1\n0.000050000 88 143 0\n"
GROUNDTRUTH = "0.0 1 2 3 0 0 0 1\n0.005 1 2 3 0 0 0 1\n"


@pytest.fixture(autouse=True)
def no_env(monkeypatch, tmp_path):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def make_seq(folder, events=EVENTS):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "events.txt").write_text(events)
    (folder / "groundtruth.txt").write_text(GROUNDTRUTH)
    return folder


@pytest.fixture
def count_parses(monkeypatch):
    calls = []
    real = ecd._read_events_stream

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(ecd, "_read_events_stream", counting)
    return calls


def test_first_read_writes_then_reopen_memory_maps(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    first = read_sequence(folder)
    assert len(count_parses) == 1
    assert not isinstance(first.events.t, np.memmap)
    meta = json.loads((folder / ".eventpose-cache" / "events-asis-auto.json").read_text())
    assert meta["num_events"] == 3 and (meta["width"], meta["height"]) == (240, 180)
    assert meta["source_size"] == os.stat(folder / "events.txt").st_size
    assert sorted(p.name for p in (folder / ".eventpose-cache" / meta["data"]).iterdir()) == \
        ["p.npy", "t.npy", "x.npy", "y.npy"]

    second = read_sequence(folder)
    assert len(count_parses) == 1  # not parsed again
    for name in "txyp":
        column = getattr(second.events, name)
        assert isinstance(column, np.memmap) and not column.flags.writeable
        np.testing.assert_array_equal(column, getattr(first.events, name))
    assert second.events.p.tolist() == [1, 1, -1]
    assert len(second.poses) == 2


def test_no_cache_option(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder, use_cache=False)
    read_sequence(folder, use_cache=False)
    assert len(count_parses) == 2 and not (folder / ".eventpose-cache").exists()


def test_touching_the_source_invalidates(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    st = os.stat(folder / "events.txt")
    os.utime(folder / "events.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    read_sequence(folder)
    assert len(count_parses) == 2
    read_sequence(folder)
    assert len(count_parses) == 2


def test_modifying_the_source_invalidates(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    st = os.stat(folder / "events.txt")
    (folder / "events.txt").write_text(EVENTS + "0.1 1 1 0\n")
    os.utime(folder / "events.txt", ns=(st.st_atime_ns, st.st_mtime_ns))  # same mtime, new size
    seq = read_sequence(folder)
    assert len(count_parses) == 2 and len(seq.events) == 4
    # the replaced generation is gone
    entries = [p for p in (folder / ".eventpose-cache").iterdir() if p.is_dir()]
    assert len(entries) == 1


def test_options_that_change_the_content_have_their_own_entry(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq", "0.2 1 1 1\n0.1 2 2 0\n")
    sorted_seq = read_sequence(folder, sort=True)
    assert sorted_seq.events.t.tolist() == [0.1, 0.2]
    with pytest.raises(Exception, match="backwards"):
        read_sequence(folder)  # sort=False must not reuse the sorted cache
    read_sequence(folder, sort=True, sensor_size=(346, 260))
    assert len(count_parses) == 3
    again = read_sequence(folder, sort=True, sensor_size=(346, 260))
    assert len(count_parses) == 3 and (again.width, again.height) == (346, 260)


def test_header_sensor_size_is_cached(tmp_path):
    folder = make_seq(tmp_path / "seq", "346 260\n0.1 300 200 1\n")
    read_sequence(folder)
    seq = read_sequence(folder)
    assert isinstance(seq.events.t, np.memmap) and (seq.width, seq.height) == (346, 260)


def test_cache_dir_argument_and_env_var(tmp_path, monkeypatch, count_parses):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder, cache_dir=tmp_path / "mine")
    assert not (folder / ".eventpose-cache").exists()
    [entry] = list((tmp_path / "mine").iterdir())
    assert entry.name.startswith("seq-") and (entry / "events-asis-auto.json").exists()
    assert isinstance(read_sequence(folder, cache_dir=tmp_path / "mine").events.t, np.memmap)
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "env"))
    read_sequence(folder)
    assert len(list((tmp_path / "env").iterdir())) == 1
    assert len(count_parses) == 2


def test_unwritable_folder_falls_back_to_xdg(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    (folder / ".eventpose-cache").write_text("a file where the cache folder would go")
    read_sequence(folder)
    [entry] = list((tmp_path / "xdg" / "eventpose").iterdir())
    assert entry.name.startswith("seq-")
    assert isinstance(read_sequence(folder).events.t, np.memmap)
    assert len(count_parses) == 1


def test_zip_cache_is_keyed_on_the_zip(tmp_path, count_parses):
    archive = tmp_path / "seq.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("seq/events.txt", EVENTS)
        zf.writestr("seq/groundtruth.txt", GROUNDTRUTH)
    read_sequence(archive)
    assert (tmp_path / ".eventpose-cache" / "seq.zip" / "events-asis-auto.json").exists()
    assert isinstance(read_sequence(archive).events.t, np.memmap)
    assert len(count_parses) == 1
    with zipfile.ZipFile(archive, "a") as zf:
        zf.writestr("seq/imu.txt", "0 0 0 0 0 0 0\n")
    read_sequence(archive)
    assert len(count_parses) == 2


def test_a_killed_write_leaves_no_usable_entry(tmp_path, monkeypatch, count_parses):
    folder = make_seq(tmp_path / "seq")
    real_save = np.save

    def dying_save(path, arr, **kwargs):
        if str(path).endswith("y.npy"):
            raise OSError("disk full")
        return real_save(path, arr, **kwargs)

    monkeypatch.setattr(cache.np, "save", dying_save)
    seq = read_sequence(folder)  # the read still works
    assert len(seq.events) == 3
    assert not list((folder / ".eventpose-cache").glob("*.json"))
    monkeypatch.setattr(cache.np, "save", real_save)
    read_sequence(folder)
    assert isinstance(read_sequence(folder).events.t, np.memmap)
    assert len(count_parses) == 2


def test_a_broken_entry_is_ignored(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    meta = json.loads((folder / ".eventpose-cache" / "events-asis-auto.json").read_text())
    (folder / ".eventpose-cache" / meta["data"] / "t.npy").write_bytes(b"garbage")
    seq = read_sequence(folder)
    assert len(count_parses) == 2 and len(seq.events) == 3


def test_meta_write_is_atomic(tmp_path, monkeypatch):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    meta_path = folder / ".eventpose-cache" / "events-asis-auto.json"
    before = meta_path.read_text()

    def dying_replace(src, dst):
        raise OSError("killed before the commit")

    monkeypatch.setattr(cache.os, "replace", dying_replace)
    st = os.stat(folder / "events.txt")
    os.utime(folder / "events.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 5))
    read_sequence(folder)
    assert meta_path.read_text() == before  # the old entry, intact (and stale, so unused)
    assert not [p for p in meta_path.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("num_lines", [3, 40_000])  # one block, and many (past any sampling)
def test_a_same_size_edit_with_the_mtime_restored_is_seen(tmp_path, count_parses, num_lines):
    lines = [f"{k * 1e-5:.9f} {k % 200} {k % 150} {k % 2}" for k in range(num_lines)]
    folder = make_seq(tmp_path / "seq", "\n".join(lines) + "\n")
    events = folder / "events.txt"
    first = read_sequence(folder)
    st = os.stat(events)
    # head, middle (between the blocks a sampled hash would read), a row at 3/7, tail
    rows = (1, num_lines // 2, 3 * num_lines // 7, num_lines - 2) if num_lines > 3 else (0, 2, 1)
    for row in rows:
        fields = lines[row].split()
        fields[3] = "0" if fields[3] == "1" else "1"  # one polarity flipped: same size
        lines[row] = " ".join(fields)
        with open(events, "r+b") as f:  # in place, as an editor saving over it would
            f.write(("\n".join(lines) + "\n").encode())
        os.utime(events, ns=(st.st_atime_ns, st.st_mtime_ns))  # touch -r / cp -p
        assert os.stat(events).st_size == st.st_size and os.stat(events).st_mtime_ns == st.st_mtime_ns
        seq = read_sequence(folder)
        assert int(seq.events.p[row]) == (1 if fields[3] == "1" else -1)
    assert len(count_parses) == 1 + len(rows)  # the first read and each edit: never the stale cache
    assert int(first.events.p[1]) != int(seq.events.p[1])  # the cache of the first read was not served


def test_an_in_place_edit_is_seen_even_with_every_stat_field_kept(tmp_path, count_parses, monkeypatch):
    """The content hash covers every byte: with the stat fields forged equal (as a filesystem
    with coarse timestamps might show them), a flipped byte mid-file still misses the cache."""
    lines = [f"{k * 1e-5:.9f} {k % 200} {k % 150} {k % 2}" for k in range(40_000)]
    folder = make_seq(tmp_path / "seq", "\n".join(lines) + "\n")
    events = folder / "events.txt"
    size = os.stat(events).st_size
    monkeypatch.setattr(cache, "_stat_fields", lambda st: (size, 1, 2, 3, 4))
    read_sequence(folder)
    cache._memo.clear()
    read_sequence(folder)
    assert len(count_parses) == 1  # the same bytes: served from the cache
    row = 3 * len(lines) // 7
    flipped = "0" if lines[row][-1] == "1" else "1"
    lines[row] = lines[row][:-1] + flipped
    events.write_text("\n".join(lines) + "\n")
    assert int(read_sequence(folder).events.p[row]) == (1 if flipped == "1" else -1)
    assert len(count_parses) == 2  # the edit was parsed, not served stale


def test_an_unchanged_file_is_not_hashed_again(tmp_path, count_parses, monkeypatch):
    monkeypatch.setattr(cache, "_RACY_NS", 0)
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    hashes = []
    real = cache._content_hash
    monkeypatch.setattr(cache, "_content_hash", lambda fd, size: hashes.append(size) or real(fd, size))
    cache._memo.clear()  # as a new process
    read_sequence(folder)
    read_sequence(folder)
    assert hashes == [] and len(count_parses) == 1  # the stat fields stored with the hash vouch for it
    os.chmod(folder / "events.txt", 0o644)  # the ctime moves: hashed again
    read_sequence(folder)
    assert len(hashes) == 1


def test_a_hash_taken_right_after_a_write_is_not_trusted_on_stat_alone(tmp_path, monkeypatch):
    folder = make_seq(tmp_path / "seq")
    read_sequence(folder)
    hashes = []
    real = cache._content_hash
    monkeypatch.setattr(cache, "_content_hash", lambda fd, size: hashes.append(size) or real(fd, size))
    cache._memo.clear()
    read_sequence(folder)  # the file's ctime is within _RACY_NS of its hash: hashed again
    assert len(hashes) == 1


def test_a_file_replaced_by_another_with_the_same_size_and_mtime_is_seen(tmp_path, count_parses):
    folder = make_seq(tmp_path / "seq")
    events = folder / "events.txt"
    read_sequence(folder)
    st = os.stat(events)
    other = tmp_path / "other.txt"
    other.write_text(EVENTS.replace("33 39 1", "34 39 1"))
    os.utime(other, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.replace(other, events)
    assert int(read_sequence(folder).events.x[0]) == 34 and len(count_parses) == 2
