"""``jaxmarl-lab reproduce influence-value-games``: Fig. 4-7 of paper 003 (Sec. 5).

Barrios-Aranibar and Alsina compare independent (IQ), joint-action (JAQ) and
influence-value (IVQ) Q-learners on the penalty game (Fig. 4: probability of converging to
an optimal equilibrium vs k, for T = 16 * decay^t with decay 0.998, 0.999, 0.9999), the
climbing game (Fig. 5: that probability vs the decay rate) and the two-agent grid game
(Fig. 6-7: probability of reaching (3, 3) and the path length, vs the decay rate). We add
independent Sarsa(lambda) to the grid game.

Every figure point is (learner, decay, k); all points of one learner in one figure are ONE
compiled program: the traced decay and k (a leaf of the env params) are vmapped over a run
axis of (point, seed) and trained by the runner
(:func:`jaxmarl_lab.experiments.points.run_points`). Choices where the text is silent are
in docs/coordination_games.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from jaxmarl_lab.core.registry import make
from jaxmarl_lab.experiments.outputs import (output_dir, whole, write_csv,
                                             write_summary_json)
from jaxmarl_lab.experiments.points import run_points
from jaxmarl_lab.experiments.reproductions import Reproduction
from jaxmarl_lab.learners.tabular.coordination import summarize_outcomes
from jaxmarl_lab.metrics.stats import describe

NAME = "influence-value-games"
DEFAULT_RUNS = 1000
PENALTY_DECAYS = (0.998, 0.999, 0.9999)
PENALTY_K = (0.0, -3.0, -6.0, -9.0, -12.0, -15.0)
CLIMBING_DECAYS = (0.99, 0.995, 0.998, 0.999, 0.9995, 0.9997, 0.9999)
GRID_DECAYS = (0.99, 0.995, 0.999, 0.9995, 0.9999)
GRID_K = -10.0

#: Repeated games: the text's lambda = 0.1 read as the learning rate (no other rate is
#: named, and a one-state game has nothing to discount); 10000 plays per run.
MATRIX_LEARNER = {"n_episodes": 10_000, "alpha": 0.1, "gamma": 0.0, "temperature": 16.0,
                  "steps_per_chunk": 500}
#: Grid game: alpha = 1 (text), lambda = 0.1 read as the discount; 2000 training episodes.
GRID_LEARNER = {"n_episodes": 2000, "alpha": 1.0, "gamma": 0.1, "temperature": 16.0,
                "steps_per_chunk": 500}
GRID_ENV = {"max_steps": 20, "k": GRID_K}

MATRIX_LEARNERS = (("IQ", "iq", {}), ("JAQ", "jaq", {}), ("IVQ", "ivq", {}))
PENALTY_BETA, CLIMBING_BETA = 0.05, 0.1  # IVQ's beta, per game as the text gives it (Sec. 6)
GRID_LEARNERS = (("IQ-A", "iq", {"state": "own"}), ("IQ-B", "iq", {"state": "joint"}),
                 ("JAQ", "jaq", {}), ("IVQ", "ivq", {"beta": 0.1}),
                 ("Sarsa(λ)", "sarsa_lambda", {"lambda": 0.1}))

PAPER = {
    "penalty": "k = 0: IQ, JAQ and IVQ converge to the optimal equilibrium with probability "
               "one; the probability falls as k decreases; JAQ performs best overall, but "
               "for k near 0 IVQ and IQ beat JAQ and IVQ is best (Fig. 4, 100 runs a point).",
    "climbing": "IQ and JAQ cannot converge to the optimal equilibrium (a0, b0) (probability "
                "0); IVQ is the only one with a non-zero probability, which depends on the "
                "decay; best decay 0.9997 with probability near 0.7 (Fig. 5).",
    "grid": "JAQ has the smallest probability of reaching (3, 3); IQ-B and IVQ behave almost "
            "alike; with more exploration (slower decay) the probability falls for the "
            "independent learners and rises for IVQ; more exploration gives shorter paths; "
            "IVQ has the best probability of converging to the optimum (Fig. 6-7).",
}


def _matrix_rows(game: str, learners, decays, ks, runs: int, seed: int, beta: float,
                 quiet: bool = True):
    rows, timings = [], {}
    points = [{"temperature_decay": d, "k": k} for d in decays for k in ks]
    env_options = {"game": game}
    for label, lid, extra in learners:
        opts = dict(MATRIX_LEARNER, **extra)
        if lid == "ivq":
            opts["beta"] = beta
        t0 = time.perf_counter()
        res = run_points(lid, "matrix_game", env_options, opts,
                         [p if game == "penalty" else {"temperature_decay": p["temperature_decay"]}
                          for p in points], runs, seed, quiet=quiet)
        timings[label] = round(time.perf_counter() - t0, 2)
        for i, point in enumerate(points):
            s = summarize_outcomes(res["outcome"][i], res["length"][i])
            joint = res["greedy"][i]
            a1b1 = float(np.mean((joint[:, 0] == 1) & (joint[:, 1] == 1)))
            rows.append({"learner": label, "decay": point["temperature_decay"],
                         "k": point["k"] if game == "penalty" else "",
                         "runs": runs, "p_optimal": s["p_optimal"],
                         "ci95_low": s["p_optimal_ci95"][0], "ci95_high": s["p_optimal_ci95"][1],
                         "p_a1b1": a1b1})
    return rows, timings


def _path_range() -> tuple[int, int]:
    """The lengths a grid-game episode that ends on (3, 3) can have, in steps."""
    env, _ = make("coordination_grid", **GRID_ENV)
    return env.fewest_steps_to_centre, env.max_steps


def _grid_rows(runs: int, seed: int, quiet: bool = True):
    rows, timings = [], {}
    points = [{"temperature_decay": d} for d in GRID_DECAYS]
    path_range = _path_range()
    for label, lid, extra in GRID_LEARNERS:
        t0 = time.perf_counter()
        res = run_points(lid, "coordination_grid", GRID_ENV, dict(GRID_LEARNER, **extra),
                         points, runs, seed, quiet=quiet)
        timings[label] = round(time.perf_counter() - t0, 2)
        for i, point in enumerate(points):
            s = summarize_outcomes(res["outcome"][i], res["length"][i])
            lengths = res["length"][i][res["outcome"][i] == 1]
            d = describe(lengths, bounds=path_range) if lengths.size else None
            if lengths.size == 1:  # one run's length: a mean, no interval
                d |= {"ci_low": None, "ci_high": None}
            train = res["curve"][i].sum((0, 1))
            rows.append({"learner": label, "decay": point["temperature_decay"], "k": GRID_K,
                         "runs": runs, "p_centre": s["p_optimal"],
                         "ci95_low": s["p_optimal_ci95"][0], "ci95_high": s["p_optimal_ci95"][1],
                         "p_top": s["p_other"], "p_cut": s["p_cut"],
                         "mean_path_centre": d["mean"] if d else None,
                         "path_ci95_low": d["ci_low"] if d else None,
                         "path_ci95_high": d["ci_high"] if d else None,
                         "train_share_centre": float(train[1] / max(train.sum(), 1)),
                         "n_reaching_centre": int(lengths.size)})
    return rows, timings


def run(runs: int | None = None, out_root: Path = Path("runs"), quiet: bool = False) -> Path:
    runs = DEFAULT_RUNS if runs is None else runs
    start = time.perf_counter()
    timings = {}

    def log(msg):
        if not quiet:
            print(f"[{time.perf_counter() - start:7.1f}s] {msg}", flush=True)

    log(f"penalty game: {len(PENALTY_DECAYS) * len(PENALTY_K)} points x {runs} runs")
    penalty, timings["penalty"] = _matrix_rows("penalty", MATRIX_LEARNERS, PENALTY_DECAYS,
                                               PENALTY_K, runs, seed=1, beta=PENALTY_BETA,
                                               quiet=quiet)
    log(f"climbing game: {len(CLIMBING_DECAYS)} points x {runs} runs")
    climbing, timings["climbing"] = _matrix_rows("climbing", MATRIX_LEARNERS, CLIMBING_DECAYS,
                                                 (0.0,), runs, seed=2, beta=CLIMBING_BETA,
                                                 quiet=quiet)
    log(f"grid game: {len(GRID_DECAYS)} points x {runs} runs")
    grid, timings["grid"] = _grid_rows(runs, seed=3, quiet=quiet)
    log("writing")
    with whole(output_dir(out_root, NAME)) as out:  # no half-written outputs
        for name, rows in (("penalty", penalty), ("climbing", climbing), ("grid", grid)):
            write_csv(out / "tables" / f"{name}.csv", rows)
        _figures(penalty, climbing, grid, out / "figures")
        summary = {
            "reproduction": NAME, "runs_per_point": runs,
            "wall_time_s": round(time.perf_counter() - start, 1),
            "train_time_s": timings, "backend": jax.default_backend(),
            "matrix_learner": MATRIX_LEARNER, "grid_learner": GRID_LEARNER, "grid_env": GRID_ENV,
            "ivq_beta": {"penalty": PENALTY_BETA, "climbing": CLIMBING_BETA,
                         "grid": next(e["beta"] for n, _, e in GRID_LEARNERS if n == "IVQ")},
            "grid_learners": {label: {"id": lid, **extra} for label, lid, extra in GRID_LEARNERS},
            "penalty": penalty, "climbing": climbing, "grid": grid,
        }
        write_summary_json(out / "summary.json", summary)
        (out / "report.md").write_text(_markdown(summary))
        log(f"done: {out}")
    return out


def _select(rows, **match):
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def _figures(penalty, climbing, grid, folder: Path) -> None:
    from jaxmarl_lab.viz.points import sweep_panels

    def curves(rows, x_key, y_key, learners, low="ci95_low", high="ci95_high", **match):
        out = []
        for label in learners:
            sel = sorted(_select(rows, learner=label, **match), key=lambda r: r[x_key])
            out.append((label, [r[y_key] if r[y_key] is not None else np.nan for r in sel],
                        [r[low] if r[low] is not None else np.nan for r in sel] if low else None,
                        [r[high] if r[high] is not None else np.nan for r in sel] if high
                        else None))
        return out

    matrix_names = [m[0] for m in MATRIX_LEARNERS]
    grid_names = [g[0] for g in GRID_LEARNERS]
    sweep_panels([{"title": f"Fig. 4: penalty game, T = 16·{d}^t", "x": sorted(PENALTY_K),
                   "curves": curves(penalty, "k", "p_optimal", matrix_names, decay=d)}
                  for d in PENALTY_DECAYS], folder / "fig4_penalty.png", "penalty k",
                 "P(optimal equilibrium)", ylim=(-0.02, 1.02))
    x = [1 - d for d in sorted(CLIMBING_DECAYS)]
    sweep_panels([{"title": "Fig. 5: climbing game, P((a0, b0))", "x": x,
                   "curves": curves(climbing, "decay", "p_optimal", matrix_names)}],
                 folder / "fig5_climbing.png", "1 - decay (log)", "P(optimal equilibrium)",
                 logx=True, ylim=(-0.02, 1.02))
    xg = [1 - d for d in sorted(GRID_DECAYS)]  # the curves are sorted by decay too
    sweep_panels([{"title": f"Fig. 6: grid game, P(reach (3,3)), k = {GRID_K:g}", "x": xg,
                   "curves": curves(grid, "decay", "p_centre", grid_names)}],
                 folder / "fig6_grid_probability.png", "1 - decay (log)", "P(reach (3, 3))",
                 logx=True, ylim=(-0.02, 1.02))
    sweep_panels([{"title": f"Fig. 7: grid game, path length to (3,3), k = {GRID_K:g}",
                   "x": xg, "curves": curves(grid, "decay", "mean_path_centre", grid_names,
                                             low="path_ci95_low", high="path_ci95_high")}],
                 folder / "fig7_grid_path.png", "1 - decay (log)",
                 "mean steps to (3, 3), runs reaching it", logx=True, ylim=(0, None))


def _fmt(p, lo=None, hi=None) -> str:
    if p is None:
        return "-"
    return f"{p:.3f}" + (f" [{lo:.3f}, {hi:.3f}]" if lo is not None else "")


def _markdown(summary: dict) -> str:
    runs = summary["runs_per_point"]
    lines = [f"# {NAME}: paper 003 Fig. 4-7, {runs} runs per point", "",
             (f"Wall time {summary['wall_time_s']} s on {summary['backend']} "
              "(training per figure and learner: " + "; ".join(
                  f"{fig} " + ", ".join(f"{n} {t:.1f} s" for n, t in per.items())
                  for fig, per in summary["train_time_s"].items()) + ")."),
             "Probabilities with 95% Wilson intervals; choices in docs/coordination_games.md.",
             "", "## Fig. 4: penalty game, P(optimal equilibrium) vs k", "",
             f"Paper: {PAPER['penalty']}", ""]
    names = [m[0] for m in MATRIX_LEARNERS]
    for d in PENALTY_DECAYS:
        lines += [f"decay {d}:", "", "| k | " + " | ".join(names) + " |",
                  "|---|" + "---|" * len(names)]
        for k in PENALTY_K:
            cells = [_fmt(r["p_optimal"], r["ci95_low"], r["ci95_high"])
                     for n in names for r in _select(summary["penalty"], learner=n, decay=d, k=k)]
            lines.append(f"| {k:g} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Fig. 5: climbing game, P((a0, b0)) vs decay", "", f"Paper: {PAPER['climbing']}",
              "", "| decay | " + " | ".join(f"{n} P(a0,b0) | {n} P(a1,b1)" for n in names) + " |",
              "|---|" + "---|---|" * len(names)]
    for d in CLIMBING_DECAYS:
        cells = []
        for n in names:
            (r,) = _select(summary["climbing"], learner=n, decay=d)
            cells += [_fmt(r["p_optimal"], r["ci95_low"], r["ci95_high"]), f"{r['p_a1b1']:.3f}"]
        lines.append(f"| {d} | " + " | ".join(cells) + " |")
    gnames = [g[0] for g in GRID_LEARNERS]
    lines += ["", f"## Fig. 6-7: grid game (k = {GRID_K:g}), P(reach (3, 3)) and path length",
              "", f"Paper: {PAPER['grid']}", "",
              "Columns (tables/grid.csv): P(3,3) `p_centre` [`ci95_low`, `ci95_high`], the "
              "greedy episode ends with both agents on (3, 3); P(1,3) `p_top`, both on "
              "(1, 3); P(cut) `p_cut`, cut at the step limit with neither; mean path "
              "`mean_path_centre` [`path_ci95_*`, t interval cut to the {} to {} steps an "
              "episode to (3, 3) can take], in steps, over the greedy ".format(*_path_range())
              + "episodes that reach (3, 3) (n = `n_reaching_centre`; none: -, one: no "
              "interval); "
              "`train_share_centre`, the share of training episodes that ended on (3, 3).",
              "", "| decay | learner | P(3,3) | P(1,3) | P(cut) | mean path to (3,3) |",
              "|---|---|---|---|---|---|"]
    for d in GRID_DECAYS:
        for n in gnames:
            (r,) = _select(summary["grid"], learner=n, decay=d)
            reached = r["n_reaching_centre"]
            path = "-" if r["mean_path_centre"] is None else (
                f"{r['mean_path_centre']:.2f}"
                + ("" if r["path_ci95_low"] is None else
                   f" [{r['path_ci95_low']:.2f}, {r['path_ci95_high']:.2f}]")
                + f" (n = {reached})")
            lines.append(f"| {d} | {n} | {_fmt(r['p_centre'], r['ci95_low'], r['ci95_high'])}"
                         f" | {r['p_top']:.3f} | {r['p_cut']:.3f} | {path} |")
    lines.append("")
    return "\n".join(lines)


REPRODUCTION = Reproduction(NAME, "paper 003 Fig. 4-7: IQ, JAQ, IVQ (and Sarsa(lambda)) in "
                            "penalty, climbing and grid games", run)
