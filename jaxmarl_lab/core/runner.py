"""The host loop: jitted chunks of training, and everything with side effects between them.

Per chunk: ``jit(vmap(learner.train_chunk))`` over the run axis, then on the host a finite
check (metrics and every float leaf of the state), one ``metrics.jsonl`` line, optional
TensorBoard scalars, the progress bar, and every ``checkpoint_every`` chunks an orbax
checkpoint. Since chunks are pure functions of the state, restoring the state of chunk k and
running on gives, bit for bit, what the uninterrupted run computes.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from jaxmarl_lab.core import checkpoint
from jaxmarl_lab.core.config import Resolved, apply_overrides, parse_overrides, shape_keys_differ
from jaxmarl_lab.core.errors import ConfigError, NonFiniteError
from jaxmarl_lab.core.progress import Progress


@dataclass
class TrainResult:
    state: Any  # TrainState batched over runs
    run_dir: Path | None
    chunks: int
    summary: dict


def run_keys(seed: int, num_runs: int) -> jax.Array:
    """Run i's key is fold_in(PRNGKey(seed), i): independent of how many runs share a batch."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(
        jnp.arange(num_runs)
    )


def init_states(cfg: Resolved, run_indices=None):
    """The TrainState of every run (or of ``run_indices``), batched on a leading run axis."""
    env, params = cfg.build_env()
    learner = cfg.learner_spec.learner
    keys = run_keys(cfg.run.seed, cfg.run.num_runs)
    if run_indices is not None:
        keys = keys[jnp.asarray(run_indices)]
    return jax.jit(jax.vmap(lambda k: learner.init(k, env, params, cfg.learner_options)))(keys)


def _nonfinite(tree) -> tuple[str, int] | None:
    """(leaf name, run index) of the first non-finite float value, or None."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    for path, leaf in flat:
        arr = np.asarray(leaf)
        if not np.issubdtype(arr.dtype, np.floating):
            continue
        bad = ~np.isfinite(arr.reshape(arr.shape[0], -1)) if arr.ndim else ~np.isfinite(arr)
        if bad.any():
            run = int(np.argwhere(bad.reshape(bad.shape[0], -1).any(-1))[0, 0]) if arr.ndim else 0
            return jax.tree_util.keystr(path).strip("[]'."), run
    return None


def metric_rows(metrics: dict, num_runs: int) -> list[dict]:
    """Per-run dicts ``{"run": i, "name": v, "name/agent1": v, ...}`` of one chunk's metrics."""
    rows = [{"run": i} for i in range(num_runs)]
    for name, value in metrics.items():
        arr = np.asarray(value).reshape(num_runs, -1)
        for i in range(num_runs):
            if arr.shape[1] == 1:
                rows[i][name] = arr[i, 0].item()
            else:
                for k in range(arr.shape[1]):
                    rows[i][f"{name}/agent{k}"] = arr[i, k].item()
    return rows


def new_run_dir(cfg: Resolved) -> Path:
    name = cfg.run.name or datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(cfg.run.out_dir) / cfg.experiment / name
    if run_dir.exists():
        raise ConfigError(
            f"run.name = {name!r} is not allowed: {str(run_dir)!r} already exists "
            "(resume it with train --resume, or choose another name)"
        )
    return run_dir


def _truncate_metrics(path: Path, chunks: int) -> None:
    """Keep the metrics lines of chunks already in the restored checkpoint."""
    if not path.exists():
        return
    keep = [line for line in path.read_text().splitlines()
            if line.strip() and json.loads(line)["chunk"] <= chunks]
    path.write_text("".join(line + "\n" for line in keep))


def load_run_config(run_dir: str | Path, overrides=()) -> tuple[Resolved, dict]:
    """The resolved config of an existing run, with ``run.*`` overrides only."""
    run_dir = Path(run_dir)
    path = run_dir / "config.yaml"
    if not path.is_file() or not (run_dir / "checkpoints").is_dir():
        raise ConfigError(
            f"run directory {str(run_dir)!r} is not a run: it needs config.yaml and checkpoints/"
        )
    old = yaml.safe_load(path.read_text())
    parsed = parse_overrides(list(overrides))
    for keys, _ in parsed:
        if keys[0] != "run":
            raise ConfigError(
                f"override {'.'.join(keys)!r} is not allowed when resuming: only run.* keys "
                "can change, the rest would change what was trained"
            )
    cfg = Resolved(apply_overrides(old, parsed))
    diffs = shape_keys_differ(old, cfg.data)
    if diffs:
        raise ConfigError(f"resumed config differs from the checkpointed one in {diffs}")
    return cfg, old


def train(cfg: Resolved, run_dir: Path | None = None, resume: bool = False,
          quiet: bool = False) -> TrainResult:
    """Train every run of ``cfg`` until finished (or ``run.max_chunks``), writing ``run_dir``.

    With ``run_dir=None`` nothing is written (used by reproductions and benchmarks)."""
    learner = cfg.learner_spec.learner
    state = init_states(cfg)
    num_runs = cfg.run.num_runs
    chunk_fn = jax.jit(jax.vmap(learner.train_chunk))
    progress_fn = jax.jit(jax.vmap(learner.progress))
    chunks_done = 0
    manager = writer = None
    metrics_file = None
    if run_dir is not None:
        run_dir = Path(run_dir)
        if not resume:
            run_dir.mkdir(parents=True, exist_ok=False)
        manager = checkpoint.manager(run_dir / "checkpoints", cfg.run.max_to_keep)
        if resume:
            state, meta = checkpoint.restore(manager, state)
            chunks_done = meta["chunk"]
            _truncate_metrics(run_dir / "metrics.jsonl", chunks_done)
        (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg.data, sort_keys=False))
        metrics_file = open(run_dir / "metrics.jsonl", "a")
        if cfg.run.tensorboard:
            from tensorboardX import SummaryWriter

            writer = SummaryWriter(str(run_dir / "tensorboard"))

    done, total = (int(x.sum()) for x in progress_fn(state))
    start_time = time.perf_counter()
    start_done = done
    bar = Progress(total=total, unit=learner.unit, enabled=cfg.run.progress and not quiet,
                   description=cfg.experiment)
    bar.update(done)
    try:
        with bar:
            while done < total and (cfg.run.max_chunks is None or chunks_done < cfg.run.max_chunks):
                state, metrics = chunk_fn(state)
                metrics = jax.device_get(metrics)
                chunks_done += 1
                step = int(np.asarray(state.step).max())
                bad = _nonfinite(metrics) or _nonfinite(state)
                if bad:
                    raise NonFiniteError(run=bad[1], step=step, name=bad[0], chunk=chunks_done)
                done = int(progress_fn(state)[0].sum())
                bar.update(done)
                if metrics_file is not None:
                    line = {"chunk": chunks_done, "env_steps": step,
                            "wall_time": round(time.perf_counter() - start_time, 4),
                            "runs": metric_rows(metrics, num_runs)}
                    metrics_file.write(json.dumps(line) + "\n")
                    metrics_file.flush()
                if writer is not None:
                    for name, value in metrics.items():
                        writer.add_scalar(name, float(np.mean(value)), chunks_done)
                finished = done >= total
                if manager is not None and (chunks_done % cfg.run.checkpoint_every == 0
                                            or finished):
                    checkpoint.save(manager, chunks_done, state,
                                    {"chunk": chunks_done, "config": cfg.data})
    finally:
        if manager is not None:
            manager.wait_until_finished()
        if metrics_file is not None:
            metrics_file.close()
        if writer is not None:
            writer.close()
    if manager is not None and manager.latest_step() != chunks_done:
        checkpoint.save(manager, chunks_done, state, {"chunk": chunks_done, "config": cfg.data})
        manager.wait_until_finished()
    elapsed = time.perf_counter() - start_time
    summary = {
        "experiment": cfg.experiment,
        "finished": done >= total,
        "chunks": chunks_done,
        "env_steps_max": int(np.asarray(state.step).max()),
        "wall_time_s": round(elapsed, 3),
        f"{learner.unit}_per_s": round((done - start_done) / max(elapsed, 1e-9), 2),
        **learner.summarize(state),
    }
    if run_dir is not None:
        write_summary(run_dir, summary)
    return TrainResult(state=state, run_dir=run_dir, chunks=chunks_done, summary=summary)


def write_summary(run_dir: Path, updates: dict) -> dict:
    """Merge ``updates`` into ``run_dir/summary.json`` (written atomically)."""
    path = Path(run_dir) / "summary.json"
    summary = json.loads(path.read_text()) if path.exists() else {}
    summary.update(updates)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, path)
    return summary


def remove_partial(run_dir: Path) -> None:
    """Remove a run directory that a failed start left behind."""
    shutil.rmtree(run_dir, ignore_errors=True)
