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
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from jaxmarl_lab.core.errors import CheckpointError, ConfigError


#: subdirectory of a checkpoint directory that retired checkpoints are renamed into
TRASH = "retired"


def manager(directory: Path, max_to_keep: int) -> ocp.CheckpointManager:
    directory = Path(directory).absolute()
    _empty_trash(directory)
    # several processes (run.distributed): each keeps its own runs' checkpoints in its own
    # directory, alone (no barrier with the others, its arrays saved as host arrays)
    alone = {} if jax.process_count() == 1 else {
        "multiprocessing_options": ocp.options.MultiprocessingOptions(
            primary_host=jax.process_index(), active_processes={jax.process_index()})}
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                           enable_async_checkpointing=False,
                                           todelete_subdir=TRASH, cleanup_tmp_directories=True,
                                           **alone)
    return ocp.CheckpointManager(directory, options=options)


def save(mgr: ocp.CheckpointManager, step: int, state: Any, meta: dict) -> None:
    """Save ``state`` as checkpoint ``step``; a failed write (ENOSPC, a lost mount) is a
    :class:`CheckpointError` that names the intact checkpoint to resume from (the partial
    write is a temporary directory, removed when a manager next opens the directory)."""
    intact = mgr.latest_step()
    if jax.process_count() > 1:
        state = jax.device_get(state)
    try:
        mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                               meta=ocp.args.JsonSave(meta)))
    except OSError as exc:
        run_dir = Path(mgr.directory).parent
        kept = ("no earlier checkpoint exists" if intact is None
                else f"the checkpoint of chunk {intact} is intact: free the space and resume "
                     f"with jaxmarl-lab train --resume {run_dir}")
        raise CheckpointError(f"could not save the checkpoint of chunk {step} in "
                              f"{str(mgr.directory)!r} ({exc.strerror or exc}); {kept}") from exc
    _empty_trash(Path(mgr.directory))


def _empty_trash(directory: Path) -> None:
    """Remove the retired checkpoints (a kill halfway leaves only retired files behind)."""
    shutil.rmtree(directory / TRASH, ignore_errors=True)


def restore(mgr: ocp.CheckpointManager, like: Any, step: int | None = None) -> tuple[Any, dict]:
    """The state saved at ``step`` (default: latest), with the structure of ``like``."""
    step = mgr.latest_step() if step is None else step
    if step is None:
        raise ConfigError(f"no checkpoint found in {str(mgr.directory)!r}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
        out = mgr.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()))
    except ValueError as exc:
        if "tree structures do not match" not in str(exc):
            raise
        raise ConfigError(
            f"the checkpoint in {str(mgr.directory)!r} holds a TrainState of another layout "
            "than this code builds (written by another version of the learner or env); it "
            "cannot be restored, so train it again") from None
    return out["state"], out["meta"]
