import multiprocessing as mp
import os
import time
from pathlib import Path

import pytest

from workers.cache import Cache, atomic_write

KEY = "00ff00ff00ff00ff"


def _fill_slowly(tmp: Path, tag: str, log: str | None) -> None:
    if log:
        with open(log, "a") as f:
            f.write(tag + "\n")
    for i in range(5):
        (tmp / f"part{i}").write_text(tag * 1000)
        time.sleep(0.02)
    (tmp / "tag").write_text(tag)


def _writer(root: str, tag: str, locked: bool, log: str, start: float) -> None:
    while time.time() < start:
        time.sleep(0.001)
    cache = Cache(root)
    if locked:
        cache.build("models", KEY, lambda tmp: _fill_slowly(tmp, tag, log))
    else:
        cache.put("models", KEY, lambda tmp: _fill_slowly(tmp, tag, log))


@pytest.mark.parametrize("locked", [False, True])
def test_concurrent_writers_of_one_key_leave_one_intact_entry(tmp_path, locked):
    ctx = mp.get_context("spawn")
    log = tmp_path / "fills.txt"
    start = time.time() + 1.5
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), f"w{i}", locked, str(log), start))
             for i in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    models = tmp_path / "models"
    entries = [p for p in models.iterdir() if p.is_dir()]
    assert [p.name for p in entries] == [KEY]  # no temporary folder left behind
    tag = (models / KEY / "tag").read_text()
    assert all((models / KEY / f"part{i}").read_text() == tag * 1000 for i in range(5))
    fills = log.read_text().split()
    assert len(fills) == (1 if locked else 4)  # the lock makes the others reuse the entry


def test_a_failed_fill_publishes_nothing(tmp_path):
    cache = Cache(tmp_path)

    def boom(tmp: Path) -> None:
        (tmp / "half").write_text("x")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        cache.build("demos", KEY, boom)
    assert cache.get("demos", KEY) is None
    assert [p.name for p in (tmp_path / "demos").iterdir() if p.is_dir()] == []


def test_keys_must_be_hex_and_atomic_write_replaces(tmp_path):
    cache = Cache(tmp_path)
    with pytest.raises(ValueError):
        cache.path("models", "../etc")
    with pytest.raises(ValueError):
        cache.path("nope", KEY)
    target = tmp_path / "a" / "f.json"
    atomic_write(target, "one")
    atomic_write(target, "two")
    assert target.read_text() == "two" and os.listdir(target.parent) == ["f.json"]


def test_a_fresh_build_replaces_an_older_entry_and_is_reused_after(tmp_path):
    """``fresh_after`` (a forced run's creation time): an entry built before it is rebuilt and
    replaced; one built at or after it (by the same forced sweep) is reused."""
    def fill(tag):
        return lambda tmp: (tmp / "tag").write_text(tag)

    old, reused = Cache(tmp_path).build("models", KEY, fill("old"))
    assert not reused
    kept = tmp_path / "kept"
    os.link(old / "tag", kept)  # a run folder's hard link to the old entry's file
    forced = time.time()
    entry, reused = Cache(tmp_path, fresh_after=forced).build("models", KEY, fill("new"))
    assert not reused and (entry / "tag").read_text() == "new" and entry == old
    assert entry.stat().st_mtime >= forced
    again, reused = Cache(tmp_path, fresh_after=forced).build("models", KEY, fill("third"))
    assert reused and (again / "tag").read_text() == "new"  # built by the forced sweep
    assert Cache(tmp_path).build("models", KEY, fill("x"))[1]  # unforced runs reuse it
    assert kept.read_text() == "old"  # the earlier run's files are intact
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == [KEY, f"{KEY}.lock"]
