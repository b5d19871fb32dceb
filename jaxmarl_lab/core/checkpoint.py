"""Orbax checkpoints of a batched TrainState plus a JSON record (chunk, resolved config).

The state's static fields (env, static options) are not leaves, so they are not stored:
restoring goes into an abstract target built from the config, which rebuilds them. PRNG
keys are raw ``uint32`` key data, stored like any other array.

Crash safety. Orbax writes a checkpoint into a temporary directory and renames it when
complete, so a kill during a save leaves the previous checkpoints as they were (and the
temporary directory is cleaned at the next start). Retiring an old checkpoint beyond
``max_to_keep`` is a recursive delete, though, and a kill in the middle of one left a step
directory with only part of its files that the manager still listed (found by
tests/test_crash_resume.py). So old checkpoints are first renamed into :data:`TRASH`
(atomic) and only then removed.

A process of a multi-process job (``run.distributed``) keeps its checkpoints in
:class:`ProcessLocalManager`'s format instead (one ``.npz`` per checkpoint).
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import logging
import os
import re
import shutil
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxmarl_lab.core.errors import CheckpointError, ConfigError


#: subdirectory of a checkpoint directory that retired checkpoints are renamed into
TRASH = "retired"


def has_finished(directory: Path) -> bool:
    """Whether checkpoint ``directory`` holds a finished checkpoint: orbax names one by its
    step (a process of several: ``STEP.npz``); a save cut short is a ``*-tmp-*`` directory
    (a ``.STEP.npz.tmp`` file)."""
    directory = Path(directory)
    return directory.is_dir() and any(p.name.removesuffix(".npz").isdigit()
                                      for p in directory.iterdir())


@contextlib.contextmanager
def _interrupts_after_the_save():
    """A Ctrl-C during a save takes effect once the save is done (a second one at once).

    Why: cut short, orbax leaves a temporary directory that its writer threads go on
    filling, so a run interrupted in its first save could be neither resumed nor removed
    (the threads wrote into it again after it was removed)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, None):  # ignored, or not Python's
        yield
        return
    caught, err = [], sys.stderr  # the terminal's, not the save's held-back stderr

    def hold(signum, frame):
        if caught:  # asked twice: stop now
            raise KeyboardInterrupt
        caught.append(signum)
        print("interrupt: stopping once this checkpoint is written (Ctrl-C again to stop "
              "at once)", file=err, flush=True)

    before = signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
    if caught:
        if callable(before):
            before(signal.SIGINT, None)
        elif before == signal.SIG_DFL:
            raise KeyboardInterrupt


def manager(directory: Path, max_to_keep: int):
    """The checkpoint manager of ``directory``: orbax's, or with several processes
    (``run.distributed``), or where such a process wrote it, a :class:`ProcessLocalManager`."""
    directory = Path(directory).absolute()
    if jax.process_count() > 1 or any(directory.glob("*.npz")):
        return ProcessLocalManager(directory, max_to_keep)
    _empty_trash(directory)
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                           enable_async_checkpointing=False,
                                           todelete_subdir=TRASH, cleanup_tmp_directories=True)
    return ocp.CheckpointManager(directory, options=options)


class ProcessLocalManager:
    """Checkpoints one process of several keeps alone, in its own directory: ``STEP.npz``
    with every leaf of the state (host arrays) and the JSON record. Orbax cannot do this: in
    a multi-process job it writes host arrays from process 0 only and refuses host-local
    jax arrays, while here each process holds different runs. A save writes a temporary
    file, syncs it and renames it into place (atomic), then removes the oldest beyond
    ``max_to_keep``, so a kill at any point leaves every listed checkpoint whole."""

    def __init__(self, directory: Path, max_to_keep: int):
        self.directory = Path(directory)
        self.max_to_keep = max_to_keep
        self.directory.mkdir(parents=True, exist_ok=True)
        for tmp in self.directory.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)

    def all_steps(self) -> list[int]:
        return sorted(int(p.stem) for p in self.directory.glob("*.npz") if p.stem.isdigit())

    def latest_step(self) -> int | None:
        steps = self.all_steps()
        return steps[-1] if steps else None

    def save(self, step: int, state: Any, meta: dict) -> None:
        leaves = jax.tree_util.tree_flatten_with_path(state)[0]
        arrays = {f"leaf{k}": np.asarray(jax.device_get(x)) for k, (_, x) in enumerate(leaves)}
        paths = [jax.tree_util.keystr(path) for path, _ in leaves]
        tmp = self.directory / f".{step}.npz.tmp"
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.asarray(json.dumps(meta)), paths=np.asarray(json.dumps(paths)),
                     **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.directory / f"{step}.npz")
        for old in self.all_steps()[:-self.max_to_keep]:
            (self.directory / f"{old}.npz").unlink(missing_ok=True)

    def restore(self, step: int, like: Any) -> tuple[Any, dict]:
        """``step``'s state in the structure of ``like``; a file whose leaf paths (field
        names) differ from ``like``'s is refused as orbax refuses it, not read by position
        into other fields (files written before the paths were stored are checked by leaf
        count only)."""
        with_paths, treedef = jax.tree_util.tree_flatten_with_path(like)
        leaves = [x for _, x in with_paths]
        with np.load(self.directory / f"{step}.npz") as data:
            stored = [f for f in data.files if f.startswith("leaf")]
            paths = [jax.tree_util.keystr(path) for path, _ in with_paths]
            if len(stored) != len(leaves) or (
                    "paths" in data.files and json.loads(str(data["paths"])) != paths):
                raise ValueError("tree structures do not match")
            out = [jnp.asarray(data[f"leaf{k}"], dtype=x.dtype) for k, x in enumerate(leaves)]
            meta = json.loads(str(data["meta"]))
        return jax.tree.unflatten(treedef, out), meta

    def wait_until_finished(self) -> None:
        """Saves are synchronous (one atomic rename each): nothing to wait for."""


def save(mgr: ocp.CheckpointManager, step: int, state: Any, meta: dict) -> None:
    """Save ``state`` as checkpoint ``step``; a failed write (ENOSPC, a lost mount) is a
    :class:`CheckpointError` that names the intact checkpoint to resume from (the partial
    write is a temporary directory, removed when a manager next opens the directory).

    On a real full disk the array writes fail inside tensorstore, which orbax raises as a
    ``ValueError("RESOURCE_EXHAUSTED: ... [os_error_code='28']")`` after logging each
    writer thread's traceback through absl, and its other writers' callbacks print
    "Event loop is closed" tracebacks. What the save logs or prints is therefore held back
    and shown only if the save succeeds or fails for another reason; a failed write is the
    one sentence of the CheckpointError, which names the cause."""
    intact = mgr.latest_step()
    absl_log, held_log, held_err = logging.getLogger("absl"), _Hold(), io.StringIO()
    cause = None
    absl_log.addFilter(held_log)
    try:
        with _interrupts_after_the_save():
            _save(mgr, step, state, meta, held_err)
    except (OSError, ValueError) as exc:
        cause = _io_failure(exc)
        if cause is None:
            raise
        with contextlib.redirect_stderr(held_err):
            _drain(held_err)
        _quiet_abandoned_writes()
        run_dir = Path(mgr.directory).parent
        kept = ("no earlier checkpoint exists" if intact is None
                else f"the checkpoint of chunk {intact} is intact: free the space and resume "
                     f"with jaxmarl-lab train --resume {run_dir}")
        raise CheckpointError(f"could not save the checkpoint of chunk {step} in "
                              f"{str(mgr.directory)!r} ({cause}); {kept}") from exc
    finally:
        absl_log.removeFilter(held_log)
        if cause is None:  # saved, or failed for another reason: show what it said
            sys.stderr.write(held_err.getvalue())
            for record in held_log.records:
                absl_log.handle(record)
    if not isinstance(mgr, ProcessLocalManager):
        _empty_trash(Path(mgr.directory))


def _save(mgr, step: int, state: Any, meta: dict, held_err: io.StringIO) -> None:
    if isinstance(mgr, ProcessLocalManager):
        mgr.save(step, state, meta)
    else:
        with contextlib.redirect_stderr(held_err):
            mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                   meta=ocp.args.JsonSave(meta)))


def _drain(buffer: io.StringIO, quiet_s: float = 0.3, most_s: float = 5.0) -> None:
    """Wait (stderr held in ``buffer``) until the writers still in flight after a failed
    save have reported: nothing new for ``quiet_s``, or ``most_s`` at most."""
    end, size = time.monotonic() + most_s, -1
    while size != buffer.tell() and time.monotonic() < end:
        size = buffer.tell()
        gc.collect()  # finished futures may report when they are collected
        time.sleep(quiet_s)


#: orbax's per-array write coroutines (``async_serialize_from_host.<locals>.write_fragment``)
ABANDONED_COROUTINE = r"coroutine '[^']*write_fragment' was never awaited"


def _quiet_abandoned_writes() -> None:
    """The writes orbax abandoned when the save failed are futures whose error nobody reads;
    when they are collected (at exit, often) asyncio logs "Future exception was never
    retrieved" with a traceback. Drop those records for write failures (once installed,
    for the rest of the process); anything else asyncio logs is shown. Depending on when
    the failure struck, a write coroutine may not have started at all, and Python warns
    that it was "never awaited" when it is collected: that warning is dropped too."""
    log = logging.getLogger("asyncio")
    if not any(isinstance(f, _AbandonedWrite) for f in log.filters):
        log.addFilter(_AbandonedWrite())
    warnings.filterwarnings("ignore", message=ABANDONED_COROUTINE, category=RuntimeWarning)


class _AbandonedWrite(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not ("never retrieved" in record.getMessage() and exc is not None
                    and _io_failure(exc) is not None)


class _Hold(logging.Filter):
    """Keeps the records of a logger instead of emitting them."""

    def __init__(self):
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def filter(self, record: logging.LogRecord) -> bool:
        self.records.append(record)
        return False


def _io_failure(exc: Exception) -> str | None:
    """The cause of a failed write (``"No space left on device"``), or None when ``exc`` is
    not one: an OSError, or tensorstore's error text carrying an ``os_error_code``."""
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    code = re.search(r"os_error_code='?(\d+)", str(exc))
    return os.strerror(int(code.group(1))) if code else None


def _empty_trash(directory: Path) -> None:
    """Remove the retired checkpoints (a kill halfway leaves only retired files behind)."""
    shutil.rmtree(directory / TRASH, ignore_errors=True)


def restore(mgr: ocp.CheckpointManager, like: Any, step: int | None = None,
            on_damaged: Callable[[str], None] | None = None) -> tuple[Any, dict]:
    """The state saved at ``step`` (default: latest), with the structure of ``like``.

    Its arrays are uncommitted, on the default device, as in a freshly built state, so the
    runner spreads a resumed run's groups over the devices as it does a fresh run's (a
    restore committed to one device made the first repack after a resume fail on two).

    A checkpoint that cannot be read (truncated, corrupted on disk, edited) is a
    :class:`ConfigError` naming it and the cause. With ``on_damaged`` (a resume) the newest
    readable checkpoint is restored instead: the unreadable newer ones are moved into
    :data:`DAMAGED` (kept, and out of the manager's list, so their chunk numbers can be
    saved again) and ``on_damaged`` gets one sentence saying so."""
    steps = [step] if step is not None else sorted(mgr.all_steps(), reverse=True)
    if not steps:
        raise ConfigError(f"no checkpoint found in {str(mgr.directory)!r}")
    damaged: list[tuple[int, str]] = []
    for s in steps if on_damaged is not None else steps[:1]:
        try:
            state, meta = _restore_step(mgr, like, s)
        except _Unreadable as exc:
            damaged.append((s, str(exc)))
            continue
        if damaged:
            aside = _set_aside(mgr, [d for d, _ in damaged])
            on_damaged(f"{_name(damaged)} in {str(mgr.directory)!r} cannot be read "
                       f"({_causes(damaged)}); resuming from checkpoint {s}, the newest "
                       f"readable one (the damaged ones are kept in {str(aside)!r})")
        return state, meta
    run_dir = Path(mgr.directory).parent
    if on_damaged is None:
        (s, why), = damaged
        raise ConfigError(f"checkpoint {s} in {str(mgr.directory)!r} cannot be read ({why}): "
                          "it is damaged (a disk error or an edit); jaxmarl-lab train --resume "
                          f"{run_dir} goes back to the newest readable checkpoint")
    raise ConfigError(f"no checkpoint in {str(mgr.directory)!r} can be read "
                      f"({_causes(damaged)}): they are damaged (a disk error or an edit), so "
                      "the run has to be trained again")


def _name(damaged: list[tuple[int, str]]) -> str:
    """``checkpoint 3`` or ``checkpoints 3, 2``."""
    steps = ", ".join(str(d) for d, _ in damaged)
    return f"checkpoint{'s' if len(damaged) > 1 else ''} {steps}"


def _causes(damaged: list[tuple[int, str]]) -> str:
    """The cause, or ``3: cause; 2: cause`` for several."""
    if len(damaged) == 1:
        return damaged[0][1]
    return "; ".join(f"{d}: {why}" for d, why in damaged)


#: subdirectory of a checkpoint directory that a resume moves unreadable checkpoints into
DAMAGED = "damaged"


class _Unreadable(Exception):
    """A checkpoint's files could not be read back; the message is the cause, short."""


def _same_shapes(state, meta: dict, like) -> tuple[Any, dict]:
    """``(state, meta)``, if every leaf has the shape of ``like``'s: both managers return the
    stored shapes whatever the target's, so a checkpoint of another layout with the same
    fields (another count of runs or envs, another process's share) is refused here."""
    if any(np.shape(a) != tuple(x.shape if hasattr(x, "shape") else np.shape(x))
           for a, x in zip(jax.tree.leaves(state), jax.tree.leaves(like))):
        raise ValueError("tree structures do not match (leaf shapes)")
    return state, meta


def _restore_step(mgr, like: Any, step: int) -> tuple[Any, dict]:
    """Checkpoint ``step`` as uncommitted arrays (see :func:`restore`). What orbax logs or
    prints while it fails to read (tensorstore errors, "Event loop is closed" tracebacks of
    its reader threads) is held back and dropped; the failure is one :class:`_Unreadable`."""
    absl_log, held_log, held_err = logging.getLogger("absl"), _Hold(), io.StringIO()
    failed = False
    absl_log.addFilter(held_log)
    try:
        with contextlib.redirect_stderr(held_err):
            if isinstance(mgr, ProcessLocalManager):
                return _same_shapes(*mgr.restore(step, like), like)
            # numpy targets: orbax reads into host arrays, which jnp.asarray puts on the
            # default device uncommitted (a jax target would commit them to its device)
            # (a sweep's resume passes jax.ShapeDtypeStruct leaves: the same)
            target = jax.tree.map(
                lambda x: np.empty(x.shape, x.dtype)
                if isinstance(x, jax.Array | jax.ShapeDtypeStruct)
                else ocp.utils.to_shape_dtype_struct(x), like)
            out = mgr.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore()))
            state = jax.tree.map(jnp.asarray, out["state"])
            return _same_shapes(state, out["meta"], like)
    except ValueError as exc:
        failed = True  # what orbax said on the way is dropped either way
        if "tree structures do not match" in str(exc):
            raise ConfigError(
                f"the checkpoint in {str(mgr.directory)!r} holds a TrainState of another "
                "layout than this code builds (written by another version of the learner or "
                "env); it cannot be restored, so train it again") from None
        raise _Unreadable(_short(exc)) from exc
    except (TypeError, AttributeError, NameError):
        raise  # a bug, not a damaged file
    except Exception as exc:  # tensorstore, zstd, json, zip, a short read: all damage
        failed = True
        raise _Unreadable(_short(exc)) from exc
    finally:
        if failed:  # the filter first: the drain is where the late callbacks come in
            _quiet_failed_reads()
            with contextlib.redirect_stderr(held_err):
                _drain(held_err)
        absl_log.removeFilter(held_log)
        if not failed:
            sys.stderr.write(held_err.getvalue())
            for record in held_log.records:
                absl_log.handle(record)


def _short(exc: Exception, most: int = 160) -> str:
    """``Type: first line of the message``, at most ``most`` characters."""
    text = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
    return text if len(text) <= most else text[:most - 3] + "..."


def _set_aside(mgr, steps: list[int]) -> Path:
    """Move checkpoints ``steps`` into :data:`DAMAGED` and make the manager forget them."""
    directory = Path(mgr.directory)
    aside = directory / DAMAGED
    aside.mkdir(exist_ok=True)
    for step in steps:
        name = f"{step}.npz" if isinstance(mgr, ProcessLocalManager) else str(step)
        target, k = aside / name, 1
        while target.exists():  # damaged again after an earlier resume
            target, k = aside / f"{name}.{k}", k + 1
        shutil.move(str(directory / name), str(target))
    if not isinstance(mgr, ProcessLocalManager):
        mgr.reload()
    return aside


def _quiet_failed_reads() -> None:
    """After a failed read, tensorstore's reads still in flight complete on its threads and
    call back into orbax's event loop, closed by then: each callback's "RuntimeError: Event
    loop is closed" reaches ``sys.unraisablehook`` as an "Exception ignored" traceback.
    Drop exactly those (once installed, for the rest of the process); anything else goes to
    the hook that was there."""
    if not isinstance(sys.unraisablehook, _ClosedLoopFilter):
        sys.unraisablehook = _ClosedLoopFilter(sys.unraisablehook)


class _ClosedLoopFilter:
    def __init__(self, hook):
        self.hook = hook

    def __call__(self, unraisable) -> None:
        exc = unraisable.exc_value
        if not (isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"):
            self.hook(unraisable)
