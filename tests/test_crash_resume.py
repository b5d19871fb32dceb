"""SIGKILL at random moments (checkpoint saves included), resume each time: the final state
and metrics equal the uninterrupted run's, and no checkpoint on disk is ever unreadable
(issue 10): 20 kills of a small grid-world run that saves every chunk, about 2 minutes."""

import gc
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmarl_lab.core import checkpoint
from jaxmarl_lab.core.config import load_config
from jaxmarl_lab.core.runner import init_states, load_run_config, train
from conftest import ROOT

KILLS = 20
OVERRIDES = ["learner.n_episodes=60", "learner.steps_per_chunk=50", "run.num_runs=2",
             "run.max_to_keep=2", "run.progress=false"]


def cli(cache, *args):
    """``jaxmarl-lab train ARGS`` in a fresh process, sharing a compilation cache so that
    only the first start compiles."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    log = open(Path(cache).parent / "stderr.log", "ab")  # a file: a full pipe would block
    return subprocess.Popen([sys.executable, "-m", "jaxmarl_lab", "train", *args], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=log)


def checkpoints_readable(run_dir) -> int:
    """Restore every checkpoint the manager lists; returns how many there are."""
    cfg = load_run_config(run_dir)
    like = init_states(cfg)
    mgr = checkpoint.manager(run_dir / "checkpoints", cfg.run.max_to_keep)
    steps = mgr.all_steps()
    for step in steps:
        state, meta = checkpoint.restore(mgr, like, step)
        assert meta["chunk"] == step
    return len(steps)


def latest(run_dir) -> int:
    """The newest finished checkpoint on disk (-1: none)."""
    steps = [int(d.name) for d in (run_dir / "checkpoints").glob("[0-9]*") if d.name.isdigit()]
    return max(steps, default=-1)


def wait_for_a_new_checkpoint(proc, run_dir, after: int) -> bool:
    """Until a checkpoint newer than ``after`` exists (True) or the process ends (False);
    startup (imports, compiling) takes seconds and varies with the machine's load."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if latest(run_dir) > after:
            return True
        time.sleep(0.02)
    raise AssertionError("no checkpoint within 2 minutes of a start")


def metric_lines(run_dir):
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for line in lines:
        line.pop("wall_time")
    return lines


@pytest.mark.slow  # about 2 minutes; the README's test command runs it after the suite
def test_sigkill_at_random_moments_then_resume_equals_uninterrupted(tmp_path):
    root = tmp_path / "runs"
    run_dir = root / "gridworld_cq_lambda" / "killed"
    start = ["configs/gridworld_cq_lambda.yaml", *OVERRIDES, "run.checkpoint_every=1",
             f"run.out_dir={root}", "run.name=killed"]
    rng = random.Random(0)
    cache = tmp_path / "jax-cache"
    for kill in range(KILLS):
        before = latest(run_dir)
        proc = cli(cache, "--resume", str(run_dir)) if before >= 0 else cli(cache, *start)
        progressed = wait_for_a_new_checkpoint(proc, run_dir, before)
        assert progressed, (kill, proc.returncode, (tmp_path / "stderr.log").read_text())
        time.sleep(rng.uniform(0.0, 0.8))  # saves take most of a chunk: kills land in them
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert checkpoints_readable(run_dir) > 0
    final = cli(cache, "--resume", str(run_dir))
    assert final.wait() == 0, (tmp_path / "stderr.log").read_text()

    cfg = load_config(ROOT + "/configs/gridworld_cq_lambda.yaml",
                      [*OVERRIDES, "run.checkpoint_every=100000", f"run.out_dir={root}"])
    reference = train(cfg, root / "reference", quiet=True)
    killed_cfg = load_run_config(run_dir)
    mgr = checkpoint.manager(run_dir / "checkpoints", killed_cfg.run.max_to_keep)
    state, meta = checkpoint.restore(mgr, init_states(killed_cfg))
    assert meta["chunk"] == reference.chunks
    for x, y in zip(jax.tree.leaves(reference.state), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert metric_lines(run_dir) == metric_lines(root / "reference")


@pytest.mark.slow
def test_a_full_disk_is_a_clear_error_and_the_last_checkpoint_stays(tmp_path, monkeypatch,
                                                                   capsys):
    """ENOSPC injected at the third save, after orbax began its temporary directory: exit 4
    with one sentence, checkpoint 2 restorable, and a resume once space is back finishes
    with what the uninterrupted run computes (the partial write is cleaned up)."""
    import errno

    import orbax.checkpoint as ocp

    from jaxmarl_lab.cli import main

    overrides = ["learner.n_episodes=6", "learner.steps_per_chunk=200", "run.num_runs=2",
                 "run.checkpoint_every=1", "run.progress=false", f"run.out_dir={tmp_path}"]
    original = ocp.CheckpointManager.save

    def full_disk(self, step, *args, **kwargs):
        if step == 3:
            (Path(self.directory) / "3.orbax-checkpoint-tmp-1" / "state").mkdir(parents=True)
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", full_disk)
    config = ROOT + "/configs/gridworld_cq_lambda.yaml"
    assert main(["train", config, *overrides, "run.name=full", "--quiet"]) == 4
    err = capsys.readouterr().err
    assert "No space left on device" in err and "chunk 2 is intact" in err
    assert len(err.strip().splitlines()) == 1
    run_dir = tmp_path / "gridworld_cq_lambda" / "full"
    assert checkpoints_readable(run_dir) == 2
    monkeypatch.setattr(ocp.CheckpointManager, "save", original)
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0
    assert not list((run_dir / "checkpoints").glob("*tmp*"))
    reference = train(load_config(config, overrides[:-2] + ["run.progress=false"]), quiet=True)
    killed_cfg = load_run_config(run_dir)
    mgr = checkpoint.manager(run_dir / "checkpoints", killed_cfg.run.max_to_keep)
    state, _ = checkpoint.restore(mgr, init_states(killed_cfg))
    for x, y in zip(jax.tree.leaves(reference.state), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_ctrl_c_during_a_save_stops_once_the_checkpoint_is_written(tmp_path, monkeypatch,
                                                                     capsys):
    """Cut short, orbax's save left a temporary directory its writer threads went on
    filling: a run interrupted in its first save could be neither resumed nor removed."""
    cfg = load_config(os.path.join(ROOT, "configs", "gridworld_cq_lambda.yaml"), OVERRIDES)
    state = init_states(cfg)
    mgr = checkpoint.manager(tmp_path / "checkpoints", 2)
    real = checkpoint._save

    def interrupted(*args):
        os.kill(os.getpid(), signal.SIGINT)  # handled in this thread before the save starts
        real(*args)

    monkeypatch.setattr(checkpoint, "_save", interrupted)
    # Python's own handler, as a terminal gives it (a job started in the background by a
    # non-interactive shell, as CI may be, inherits SIGINT ignored)
    original = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            checkpoint.save(mgr, 1, state, {"chunk": 1})
        assert checkpoint.has_finished(tmp_path / "checkpoints") and mgr.latest_step() == 1
        assert "stopping once this checkpoint is written" in capsys.readouterr().err
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # as it was
        monkeypatch.setattr(checkpoint, "_save", real)
        checkpoint.save(mgr, 2, state, {"chunk": 2})  # no interrupt left pending
        assert mgr.latest_step() == 2
        monkeypatch.setattr(checkpoint, "_save", interrupted)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a process told to ignore it
        checkpoint.save(mgr, 3, state, {"chunk": 3})  # still ignored: no interrupt
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and mgr.latest_step() == 3
    finally:
        signal.signal(signal.SIGINT, original)


def test_after_a_failed_save_only_orbax_write_coroutines_left_unawaited_are_quiet():
    # a save that fails early leaves orbax's write coroutines unstarted; Python warns when
    # they are collected (at exit: "sys:1: RuntimeWarning: coroutine ... never awaited")
    async def write_fragment():
        """Named as orbax's per-array write coroutine."""

    async def something_else():
        """Any other coroutine."""

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        checkpoint._quiet_abandoned_writes()
        for make in (write_fragment, something_else):
            coroutine = make()
            del coroutine
            gc.collect()
    assert [str(w.message) for w in seen] == [
        f"coroutine '{something_else.__qualname__}' was never awaited"]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_failed_metrics_write_is_one_sentence_exit_4(tmp_path, monkeypatch, capsys):
    """ENOSPC outside a checkpoint save, from the kernel: ``metrics.jsonl`` opened on
    /dev/full (every write to it fails with ENOSPC). One line naming the cause, the file
    and how to resume, exit 4, no traceback; checkpoint 1 stays, and a resume with a
    writable file finishes."""
    import builtins

    from jaxmarl_lab.cli import main
    from jaxmarl_lab.core import runner

    overrides = ["learner.n_episodes=6", "learner.steps_per_chunk=200", "run.num_runs=2",
                 "run.checkpoint_every=1", "run.progress=false", f"run.out_dir={tmp_path}",
                 "run.name=full"]
    config = ROOT + "/configs/gridworld_cq_lambda.yaml"
    assert main(["train", config, *overrides, "run.max_chunks=1", "--quiet"]) == 0
    run_dir = tmp_path / "gridworld_cq_lambda" / "full"
    lines = (run_dir / "metrics.jsonl").read_text()

    def full(path, mode="r", *args, **kwargs):
        if Path(path).name == "metrics.jsonl":
            path = "/dev/full"
        return builtins.open(path, mode, *args, **kwargs)

    monkeypatch.setattr(runner, "open", full, raising=False)
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "run.max_chunks=null", "--quiet"]) == 4
    err = capsys.readouterr().err
    assert err.startswith("error: No space left on device") and \
        str(run_dir / "metrics.jsonl") in err and "train --resume" in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert checkpoints_readable(run_dir) == 1
    assert (run_dir / "metrics.jsonl").read_text() == lines
    monkeypatch.undo()
    assert main(["train", "--resume", str(run_dir), "run.max_chunks=null", "--quiet"]) == 0
    assert json.loads((run_dir / "summary.json").read_text())["finished"]


def _fill_a_small_filesystem(mount: str, out: str) -> None:
    """Run by the test below inside ``unshare -rm`` (a mount namespace of its own, so the
    tmpfs is seen by this process and its children alone and vanishes with them): train one
    chunk onto a tmpfs, shrink the tmpfs to what is used plus 8 pages (room for a metrics
    line, not for a checkpoint), resume with the CLI in a child process, then give the space
    back and resume again. Writes what it saw to ``out`` as JSON."""
    from jaxmarl_lab.cli import main
    from jaxmarl_lab.core.runner import new_run_dir

    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", mount], check=True)
    config = ROOT + "/configs/gridworld_cq_lambda.yaml"
    overrides = ["learner.n_episodes=6", "learner.steps_per_chunk=200", "run.num_runs=2",
                 "run.checkpoint_every=1", "run.progress=false", f"run.out_dir={mount}",
                 "run.name=small"]
    cfg = load_config(config, [*overrides, "run.max_chunks=1"])
    first = train(cfg, new_run_dir(cfg), quiet=True)  # checkpoint 1
    run_dir = Path(mount) / "gridworld_cq_lambda" / "small"
    fs = os.statvfs(mount)
    used = (fs.f_blocks - fs.f_bfree) * fs.f_frsize
    subprocess.run(["mount", "-o", f"remount,size={used + 8 * 4096}", mount], check=True)
    # the command as users run it, so that all it prints (interpreter exit included) is seen
    proc = subprocess.run([sys.executable, "-m", "jaxmarl_lab", "train", "--resume",
                           str(run_dir), "run.max_chunks=null", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    partial = sorted(p.name for p in (run_dir / "checkpoints").iterdir()
                     if not p.name.isdigit())
    listed = checkpoints_readable(run_dir)  # every checkpoint listed restores
    mgr = checkpoint.manager(run_dir / "checkpoints", cfg.run.max_to_keep)
    state, meta = checkpoint.restore(mgr, init_states(cfg))
    same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
               zip(jax.tree.leaves(first.state), jax.tree.leaves(state)))
    subprocess.run(["mount", "-o", "remount,size=16m", mount], check=True)
    again = main(["train", "--resume", str(run_dir), "run.max_chunks=null", "--quiet"])
    Path(out).write_text(json.dumps({
        "full_exit": proc.returncode, "error": proc.stderr, "partial": partial, "listed": listed,
        "restored_chunk": meta["chunk"], "restored_equals_saved": same,
        "resumed_exit": again,
        "finished": json.loads((run_dir / "summary.json").read_text())["finished"],
        "leftover": [p.name for p in (run_dir / "checkpoints").iterdir()
                     if not p.name.isdigit()]}))


@pytest.mark.slow
def test_a_real_full_filesystem_is_a_clear_error_and_the_last_checkpoint_stays(tmp_path):
    """The full disk for real: a tmpfs a few pages larger than one run's first checkpoint.
    Skipped where no tmpfs can be mounted in a user namespace (no ``unshare``, user
    namespaces disabled, or a seccomp policy that forbids mount)."""
    mount = tmp_path / "small"
    mount.mkdir()
    probe = subprocess.run(["unshare", "-rm", "mount", "-t", "tmpfs", "-o", "size=64k",
                            "tmpfs", str(mount)], capture_output=True, text=True) \
        if shutil.which("unshare") else None
    if probe is None or probe.returncode != 0:
        pytest.skip("cannot mount a tmpfs in a user namespace here: "
                    + (probe.stderr.strip() if probe else "no unshare"))
    out = tmp_path / "seen.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
               JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax-cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    proc = subprocess.run(["unshare", "-rm", sys.executable, __file__, str(mount), str(out)],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    seen = json.loads(out.read_text())
    assert seen["full_exit"] == 4, seen
    err = seen["error"]
    assert err.startswith("error: could not save the checkpoint of chunk 2") and \
        "No space left on device" in err and "chunk 1 is intact" in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert seen["listed"] == 1 and seen["restored_chunk"] == 1
    assert seen["restored_equals_saved"], "checkpoint 1 changed after the failed save"
    assert seen["resumed_exit"] == 0 and seen["finished"] and seen["leftover"] == [], seen


if __name__ == "__main__":
    _fill_a_small_filesystem(*sys.argv[1:3])
