"""Run folders: the lock (one process at a time, also when they race), overwrite deletes only
what the project wrote, and resume needs a run to continue."""
import json
import multiprocessing
import subprocess
import sys
import time

import pytest

from airl_torchrl.run_dir import MANIFEST, own, prepare_run_dir


def test_a_folder_locked_by_a_live_process_is_refused_and_a_dead_ones_lock_is_free(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        f"fd = os.open({str(run / '.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode())\n"
        "print('locked', flush=True); time.sleep(30)")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RuntimeError, match=f"in use by process {holder.pid}"):
            prepare_run_dir(run, overwrite=True)
    finally:
        holder.kill()
        holder.wait()
    assert prepare_run_dir(run, overwrite=False) == run  # the killed process' lock is free


def _race(folder, barrier, results):
    barrier.wait()
    try:
        prepare_run_dir(folder, overwrite=False)
        results.put("got it")
        time.sleep(1.0)  # hold the lock while the other one tries
    except (RuntimeError, FileExistsError) as err:
        results.put(type(err).__name__)


def test_two_processes_racing_for_a_folder_never_both_get_it(tmp_path):
    ctx = multiprocessing.get_context("fork")
    for i in range(10):
        barrier, results = ctx.Barrier(2), ctx.Queue()
        procs = [ctx.Process(target=_race, args=(tmp_path / f"run{i}", barrier, results))
                 for _ in range(2)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(30)
        outcomes = sorted(results.get(timeout=5) for _ in procs)
        assert outcomes.count("got it") == 1, outcomes


def test_overwrite_deletes_only_what_the_project_wrote(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    (run / "data").mkdir()
    (run / "data" / "metadata.json").write_text("{}")  # not a run of ours: no manifest
    prepare_run_dir(run, overwrite=False)  # a folder with other files is used as it is
    own(run / "seed_0" / "eval.csv").parent.mkdir()
    own(run / "summary.json").write_text("{}")
    assert json.loads((run / MANIFEST).read_text())["entries"] == ["seed_0", "summary.json"]
    with pytest.raises(FileExistsError, match="overwrite=true"):
        prepare_run_dir(run, overwrite=False)
    prepare_run_dir(run, overwrite=True)
    assert sorted(p.name for p in run.iterdir()) == [".airl_torchrl_run.json", ".lock", "data", "notes.txt"]
    assert (run / "data" / "metadata.json").is_file()


def test_a_run_without_a_manifest_is_refused_and_left_alone(tmp_path):
    run = tmp_path / "old"
    (run / "seed_0").mkdir(parents=True)
    (run / "summary.json").write_text("{}")
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match="no manifest records.*nothing was deleted"):
            prepare_run_dir(run, overwrite=overwrite)
    assert (run / "summary.json").is_file() and (run / "seed_0").is_dir()


def test_resume_needs_a_run_to_continue(tmp_path):
    for folder in (tmp_path / "mistyped", tmp_path):  # missing, and a folder without a run
        with pytest.raises(ValueError, match="holds no run to resume"):
            prepare_run_dir(folder, overwrite=False, resume=True)
    run = prepare_run_dir(tmp_path / "run", overwrite=False)
    assert prepare_run_dir(run, overwrite=False, resume=True) == run
