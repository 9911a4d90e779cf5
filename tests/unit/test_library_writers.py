"""One writer of a library at a time: a create killed with SIGKILL mid-write leaves its temporary and journal,
which the next writer removes; a second writer is refused while the first holds the lock (also `wmra learn`);
a killed holder, or a child it forked, does not keep the lock."""

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import threading
from contextlib import contextmanager
from pathlib import Path

import pytest

from controller.cli import main
from learning.library import LibraryError, lock_path, read_library, write_library, writing
from test_library import content

UNIT = str(Path(__file__).parent)


def big_content():
    """About 2.4 MB of DMPs: the size of the library the issue's killed learn was writing."""
    new = content(n_prims=150, tag="new")
    new.primitives = {k: dataclasses.replace(p, dmp_data=p.dmp_data * 2000) for k, p in new.primitives.items()}
    return new


def killed_create(path: Path) -> int:
    """Run `Library.create(path, big_content())` in a process that is SIGKILLed inside the create's transaction
    (after all rows are written, before COMMIT); returns its pid. The files it leaves are a killed learn's."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {UNIT!r})
        from learning.library import Library
        from test_library_writers import big_content

        def hang():
            print("inside the transaction", flush=True)
            time.sleep(120)

        Library.create({str(path)!r}, big_content(), before_commit=hang)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "inside the transaction"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    return proc.pid


@contextmanager
def lock_held_by_another_process(path: Path, fork_child: bool = False):
    """A process holding `writing(path)` (and its own temporary, as a create in progress has); yields
    (process, pid of a child it forked or None). SIGKILL it to release the lock the way a killed learn does."""
    script = textwrap.dedent(f"""
        import os, sys, time
        from learning.library import temporary_path, writing
        with writing({str(path)!r}):
            temporary_path({str(path)!r}).write_bytes(b"a library being written")
            child = None
            if {fork_child!r}:
                started, tell = os.pipe()
                child = os.fork()
                if child == 0:             # by now the library's at-fork handler has run in this child
                    os.write(tell, b"x")
                    time.sleep(60)
                    os._exit(0)
                os.read(started, 1)
            print("held", child, flush=True)
            time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    child = None
    try:
        word, pid = proc.stdout.readline().split()
        assert word == "held"
        child = None if pid == "None" else int(pid)
        yield proc, child
    finally:
        for pid in (proc.pid, child):
            if pid is not None:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        proc.wait(timeout=10)


def test_a_create_killed_mid_write_leaves_leftovers_that_the_next_writer_removes(tmp_path):
    path = tmp_path / "lib.sqlite"
    pid = killed_create(path)
    tmp = tmp_path / f".lib.sqlite.tmp{pid}"
    journal = tmp_path / f".lib.sqlite.tmp{pid}-journal"
    # what the issue found: the temporary (megabytes) and its journal, and no library
    assert tmp.stat().st_size > 1_000_000 and journal.exists() and not path.exists()
    write_library(path, content())
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lib.sqlite.lock", "lib.sqlite"]
    assert read_library(path).settings["tag"] == "v1"


def test_leftovers_of_a_killed_create_are_removed_however_its_pid_is_used_now(tmp_path):
    """The pid in a leftover's name may belong to a live process by now (here: this one); holding the lock,
    the writer knows no other writer is alive, so it removes them anyway. Other files are not its own."""
    path = tmp_path / "lib.sqlite"
    mine = [tmp_path / f".lib.sqlite.tmp{os.getpid()}{suffix}" for suffix in ("", "-journal", "-wal", "-shm")]
    others = [tmp_path / ".lib.sqlite.tmp-notes", tmp_path / ".lib.sqlite.tmp12x", tmp_path / ".other.tmp1"]
    for p in mine + others:
        p.write_bytes(b"left over")
    with writing(path) as removed:
        assert removed == sorted(mine)
    assert not any(p.exists() for p in mine) and all(p.exists() for p in others)


def test_a_second_writer_is_refused_while_the_first_holds_the_lock(tmp_path):
    path = tmp_path / "lib.sqlite"
    with lock_held_by_another_process(path) as (holder, _):
        its_temporary = tmp_path / f".lib.sqlite.tmp{holder.pid}"
        with pytest.raises(LibraryError, match="another wmra process is writing this library") as refused:
            write_library(path, content())
        assert str(path) in str(refused.value) and str(lock_path(path)) in str(refused.value)
        assert its_temporary.exists() and not path.exists()   # a live writer's file is never touched
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
        write_library(path, content())                       # a killed writer blocks nothing
    assert not its_temporary.exists() and read_library(path).settings["tag"] == "v1"


def test_wmra_learn_is_refused_with_one_line_while_another_writes(tmp_path, capsys):
    from synthetic_tasks import write_demos

    write_demos(tmp_path / "demos", per_location=1)
    path = tmp_path / "lib.sqlite"
    with lock_held_by_another_process(path):
        capsys.readouterr()
        code = main(["learn", str(tmp_path / "demos"), "--library", str(path), "--chains", "1", "--iterations",
                     "5", "--workers", "1"])
        err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert err[0].startswith(f"wmra: error: {path}: another wmra process is writing this library"), err
    assert not path.exists()


def test_a_child_forked_by_the_writer_does_not_keep_the_lock_after_it_is_killed(tmp_path):
    """Segmentation forks its worker processes; a worker still running after its learn was killed must not
    hold the lock (a forked child shares the lock's open file; the library closes it in every child)."""
    path = tmp_path / "lib.sqlite"
    with lock_held_by_another_process(path, fork_child=True) as (holder, child):
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
        os.kill(child, 0)                                    # the child still runs
        write_library(path, content())
    assert read_library(path).settings["tag"] == "v1"


def test_the_lock_is_reentrant_in_its_thread_and_refuses_another_thread(tmp_path):
    path = tmp_path / "lib.sqlite"
    refused = []

    def other_thread():
        try:
            write_library(path, content(tag="other"))
        except LibraryError as e:
            refused.append(str(e))

    with writing(path):
        write_library(path, content())                       # what `wmra learn` does inside its lock
        t = threading.Thread(target=other_thread)
        t.start()
        t.join(timeout=30)
    assert len(refused) == 1 and "is writing this library" in refused[0]
    assert read_library(path).settings["tag"] == "v1"
