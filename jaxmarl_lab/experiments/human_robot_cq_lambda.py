"""``jaxmarl-lab reproduce human-robot-cq-lambda``: the experiments of paper 004, Sec. III-IV.

Kartoun, Stern, Edan, "Human-Robot Collaborative Learning System for Inspection". Three
vmapped programs, on the simulated bag of :mod:`jaxmarl_lab.envs.bag_shaking`:

1. the first experiment, CQ(lambda) with the simulated human (10 autonomous training trials,
   40 collaboration trials, 25 autonomous testing trials with the original settings);
2. the second, 25 trials of plain Q(lambda) (the ``q_lambda`` learner, same parameters:
   gamma 0.9, lambda 0.5, alpha 0.05, epsilon-greedy 0.1), an independent sample;
3. a heat map of the threshold Lambda against the advisor's skill, every cell one point of
   a sweep whose runs carry their own traced (Lambda, skill) in one program.

Per stage: Z(P1), the trial time until the bag is empty (or the 100 steps are over);
Z(P2), the share of trials in which the human was called; and the reward. Each is the mean
over runs of a run's stage mean, with a t 95% interval; ``trial std`` is the standard
deviation over all trials of the stage, the paper's STD (it had one run).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxmarl_lab.core.config import Resolved
from jaxmarl_lab.core.runner import train
from jaxmarl_lab.experiments.outputs import (output_dir, whole, write_csv,
                                             write_summary_json)
from jaxmarl_lab.experiments.reproductions import Reproduction
from jaxmarl_lab.learners.tabular.human_robot import (
    STAGES,
    HumanRobotCQLambda,
    episode_records,
    measure_ranges,
    stage_stats,
    stage_table,
    trial_records,
)
from jaxmarl_lab.metrics.stats import agrees_with_paper, describe, welch
from jaxmarl_lab.viz.curves import learning_curves
from jaxmarl_lab.viz.heatmaps import heatmaps

NAME = "human-robot-cq-lambda"
DEFAULT_RUNS = 1000
#: Heat-map axes: Lambda = 0 never calls the human, Lambda = 1 calls after any failure in
#: the window; skill 0 is a random novice, 1 the expert.
THRESHOLDS = (0.0, 0.3, 0.5, 0.7, 0.9, 1.0)
SKILLS = (0.0, 0.25, 0.5, 0.75, 1.0)

#: The paper's learner settings (Sec. III-B); the threshold, window and skill are ours.
PAPER_Q = {"alpha0": 0.05, "gamma": 0.9, "lambda": 0.5, "learning_rate": "constant",
           "exploration": "epsilon_greedy", "epsilon": 0.1, "steps_per_chunk": 500}
CQ_LEARNER = {"id": "human_robot_cq_lambda", **PAPER_Q, "training_trials": 10,
              "collaboration_trials": 40, "testing_trials": 25, "window": 10,
              "threshold": 0.9, "skill": 0.8}
Q_LEARNER = {"id": "q_lambda", **PAPER_Q, "n_episodes": 25}

#: Sec. IV: (experiment, stage) -> {measure: (mean, std)}; Z(P2) as a share.
PAPER = {
    ("CQ(lambda)", "training"): {"time_s": (15.62, 2.41), "reward": (32.0, 47.33)},
    ("CQ(lambda)", "collaboration"): {"time_s": (10.46, 11.82), "reward": (94.5, 22.18),
                                      "intervention_rate": (0.325, None)},
    ("CQ(lambda)", "testing"): {"time_s": (12.55, 3.99), "reward": (93.6, 21.8)},
    ("Q(lambda)", "all 25 trials"): {"time_s": (11.17, 3.17), "reward": (50.4, 48.69)},
}
PAPER_IMPROVEMENT_PCT = 21.25


def _config(tag: str, learner: dict, runs: int, seed: int, quiet: bool) -> Resolved:
    return Resolved({"experiment": f"{NAME}-{tag}", "env": {"id": "bag_shaking"},
                     "learner": dict(learner),
                     "run": {"num_runs": runs, "seed": seed, "progress": not quiet}})


def _q_stage(state) -> tuple[dict, np.ndarray, np.ndarray]:
    """The Q(lambda) experiment as one stage row, and its per-trial rewards and times."""
    rewards, times = episode_records(state)
    ranges = measure_ranges(state.env_params)
    row = {"stage": "all 25 trials", "trials": rewards.shape[1]}
    for label, x in (("reward", rewards), ("time_s", times)):
        row |= {f"{label}_{k}": v for k, v in stage_stats(x, ranges[label]).items()}
    return row, rewards, times


def _sweep_hyper(cfg: Resolved, per_cell: int):
    """Traced (Lambda, skill) per run: cell c = (threshold i, skill j) holds runs
    c * per_cell ... (c + 1) * per_cell - 1."""
    base = HumanRobotCQLambda().hyper(cfg.learner_options, cfg.build_env()[1])
    grid = np.array([(t, s) for t in THRESHOLDS for s in SKILLS], np.float32)
    cells = np.repeat(grid, per_cell, axis=0)
    runs = len(cells)
    hyper = jax.tree.map(lambda x: jnp.broadcast_to(x, (runs, *jnp.shape(x))), base)
    return hyper.replace(threshold=jnp.asarray(cells[:, 0]), skill=jnp.asarray(cells[:, 1]))


def run(runs: int | None = None, out_root: Path = Path("runs"), quiet: bool = False) -> Path:
    runs = DEFAULT_RUNS if runs is None else REPRODUCTION.check_runs(runs)
    per_cell = max(2, runs // 5)  # an interval needs two runs in a cell
    start = time.perf_counter()
    timings = {}

    cq_cfg = _config("cq", CQ_LEARNER, runs, 0, quiet)
    t0 = time.perf_counter()
    cq = train(cq_cfg, quiet=quiet).state
    timings["cq_lambda"] = round(time.perf_counter() - t0, 2)

    q_cfg = _config("q", Q_LEARNER, runs, 1, quiet)
    t0 = time.perf_counter()
    q = train(q_cfg, quiet=quiet).state
    timings["q_lambda"] = round(time.perf_counter() - t0, 2)

    sweep_runs = per_cell * len(THRESHOLDS) * len(SKILLS)
    sweep_cfg = _config("sweep", CQ_LEARNER, sweep_runs, 2, quiet)
    t0 = time.perf_counter()
    sweep = train(sweep_cfg, quiet=quiet, hyper=_sweep_hyper(sweep_cfg, per_cell)).state
    timings["heatmap"] = round(time.perf_counter() - t0, 2)

    with whole(output_dir(out_root, NAME)) as out:  # no half-written outputs
        stages = [("CQ(lambda)", row) for row in stage_table(cq)]
        q_row, q_rewards, q_times = _q_stage(q)
        stages.append(("Q(lambda)", q_row))
        rows = []
        for experiment, row in stages:
            paper = PAPER.get((experiment, row["stage"]), {})
            for measure in ("reward", "time_s", "intervention_rate"):
                if f"{measure}_mean" not in row:
                    continue
                p_mean, p_std = paper.get(measure, (None, None))
                rows.append({"experiment": experiment, "stage": row["stage"],
                             "trials": row["trials"], "measure": measure, "runs": runs,
                             "mean": row[f"{measure}_mean"],
                             "ci95_low": row[f"{measure}_ci95_low"],
                             "ci95_high": row[f"{measure}_ci95_high"],
                             "trial_std": row[f"{measure}_trial_std"],
                             "paper_mean": p_mean, "paper_std": p_std})
        write_csv(out / "tables" / "stages.csv", rows)

        cq_rewards, cq_times, cq_called = trial_records(cq)
        bounds = np.cumsum(cq.stages)
        testing = slice(int(bounds[1]), int(bounds[2]))
        tests = []
        # what the paper claims, as (a difference?, its sign: CQ testing - Q(lambda)); its
        # reward claim has no test, read as "CQ(lambda) higher"
        for measure, a, b, paper, (differs, sign) in (
                ("reward", cq_rewards[:, testing], q_rewards, "improvement of 21.25% in reward",
                 (True, 1.0)),
                ("time_s", cq_times[:, testing], q_times, "no significant difference in Z(P1)",
                 (False, 0.0))):
            a, b = np.nanmean(a, axis=1), np.nanmean(b, axis=1)
            test = welch(a, b)
            tests.append({"measure": measure, "cq_testing_mean": float(a.mean()),
                          "q_lambda_mean": float(b.mean()), "t": test["t"], "df": test["df"],
                          "p_value": test["p"],  # no test (one constant value): NaN
                          "significant_at_0.05": (None if math.isnan(test["p"]) else
                                                  bool(test["p"] < 0.05)),
                          "paper": paper,
                          "agrees_with_paper": agrees_with_paper(
                              test["p"], float(a.mean() - b.mean()), differs, sign)})
        write_csv(out / "tables" / "tests.csv", tests)

        heat = _heatmap_table(sweep, per_cell)
        write_csv(out / "tables" / "heatmap.csv", heat)

        cq_test_reward = float(np.nanmean(cq_rewards[:, testing]))
        q_reward = float(np.nanmean(q_rewards))
        summary = {
            "reproduction": NAME,
            "runs": runs,
            "heatmap_runs_per_cell": per_cell,
            "stages": rows,
            "tests": tests,
            "improvement_reward_pct": 100 * (cq_test_reward - q_reward) / q_reward,
            "paper_improvement_reward_pct": PAPER_IMPROVEMENT_PCT,
            "train_time_s": timings,
            "wall_time_s": round(time.perf_counter() - start, 2),
            "cq_learner": CQ_LEARNER,
            "q_learner": Q_LEARNER,
        }
        write_summary_json(out / "summary.json", summary)
        (out / "report.md").write_text(_markdown(summary, heat))
        _figures(cq_rewards, cq_times, cq_called, q_rewards, cq.stages, heat,
                 measure_ranges(cq.inner.env_params), out / "figures")
    return out


def _heatmap_table(sweep, per_cell: int) -> list[dict]:
    rewards, _, called = trial_records(sweep)
    training, collaboration, testing = sweep.stages
    collab = slice(training, training + collaboration)
    test = slice(training + collaboration, training + collaboration + testing)
    rows = []
    for c, (threshold, skill) in enumerate((t, s) for t in THRESHOLDS for s in SKILLS):
        runs = slice(c * per_cell, (c + 1) * per_cell)
        final = describe(np.nanmean(rewards[runs, test], axis=1),
                         bounds=measure_ranges(sweep.inner.env_params)["reward"])
        rows.append({"threshold": threshold, "skill": skill, "runs": per_cell,
                     "testing_reward_mean": final["mean"],
                     "testing_reward_ci95_low": final["ci_low"],
                     "testing_reward_ci95_high": final["ci_high"],
                     "collaboration_reward_mean": float(np.nanmean(rewards[runs, collab])),
                     "intervention_rate_mean": float(called[runs, collab].mean())})
    return rows


def _grid(heat: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in heat]).reshape(len(THRESHOLDS), len(SKILLS))


def _figures(cq_rewards, cq_times, cq_called, q_rewards, stages, heat, ranges: dict,
             folder: Path) -> None:
    """The curves' bands keep to each measure's range (``ranges``: :func:`measure_ranges`)."""
    vlines = np.cumsum(stages)[:-1]
    learning_curves(
        [{"title": "CQ(λ) with the simulated human", "curves": [("CQ(λ)", cq_rewards)],
          "vlines": vlines, "vlabels": STAGES},
         {"title": "plain Q(λ)", "curves": [("Q(λ)", q_rewards)]}],
        folder / "reward_per_trial.png", "reward per trial", xlabel="trial",
        bounds=ranges["reward"])
    learning_curves(
        [{"title": "CQ(λ): trial time Z(P1)", "curves": [("time", cq_times)],
          "vlines": vlines, "vlabels": STAGES, "ylabel": "trial time (s)",
          "bounds": ranges["time_s"]},
         {"title": "CQ(λ): human called", "curves": [("Z(P2)", cq_called.astype(float))],
          "vlines": vlines, "vlabels": STAGES,
          "ylabel": "share of runs calling the human", "bounds": ranges["intervention_rate"]}],
        folder / "time_and_interventions.png", "", xlabel="trial", sharey=False)
    heatmaps(
        [{"title": "collaboration-stage reward",
          "values": _grid(heat, "collaboration_reward_mean"), "rows": THRESHOLDS,
          "cols": SKILLS, "label": "mean reward", "vmin": 0, "vmax": 100, "fmt": "{:.1f}"},
         {"title": "testing-stage reward (the robot alone)",
          "values": _grid(heat, "testing_reward_mean"), "rows": THRESHOLDS, "cols": SKILLS,
          "label": "mean reward", "vmin": 0, "vmax": 100, "fmt": "{:.1f}"},
         {"title": "intervention rate Z(P2)", "values": _grid(heat, "intervention_rate_mean"),
          "rows": THRESHOLDS, "cols": SKILLS, "label": "share of collaboration trials",
          "vmin": 0, "vmax": 1, "cmap": "magma"}],
        folder / "heatmap_threshold_skill.png", "advisor skill", "threshold Λ",
        fmt="{:.2f}")


def _fmt(x, digits=1, scale=1) -> str:
    """``x * scale`` to ``digits``; None (a stage no run reached) as -."""
    return "-" if x is None else f"{x * scale:.{digits}f}"


def _markdown(summary: dict, heat: list[dict]) -> str:
    lines = [f"# {NAME}: paper 004 on a simulated bag, {summary['runs']} runs", "",
             "Ours: mean over runs of each run's stage mean [95% CI], and the std over all "
             "trials of the stage; the paper: one run's mean (STD over its trials).", "",
             "| experiment | stage | measure | ours mean [95% CI] | ours trial std | paper |",
             "|---|---|---|---|---|---|"]
    for r in summary["stages"]:
        rate = r["measure"] == "intervention_rate"
        scale, digits = (100, 1) if rate else (1, 2)
        unit = "%" if rate else ""
        low, high = r["ci95_low"], r["ci95_high"]  # a rate's: clipped to [0, 1] (stage_table)
        paper = "-" if r["paper_mean"] is None else (
            f"{_fmt(r['paper_mean'], digits, scale)}{unit}"
            + ("" if r["paper_std"] is None else f" ({_fmt(r['paper_std'], digits)})"))
        lines.append(
            f"| {r['experiment']} | {r['stage']} | {r['measure']} | "
            f"{_fmt(r['mean'], digits, scale)}{unit} [{_fmt(low, digits, scale)}{unit}, "
            f"{_fmt(high, digits, scale)}{unit}] | "
            f"{_fmt(r['trial_std'], digits, scale)}{unit} | {paper} |")
    lines += ["", "## CQ(lambda) testing stage vs Q(lambda) (Welch t-test over runs)", "",
              "| measure | CQ testing | Q(lambda) | p | significant | the paper says | agrees |",
              "|---|---|---|---|---|---|---|"]
    said = {True: "yes", False: "no", None: "no test"}
    for t in summary["tests"]:
        p = "-" if t["p_value"] is None or math.isnan(t["p_value"]) else f"{t['p_value']:.3g}"
        lines.append(f"| {t['measure']} | {t['cq_testing_mean']:.2f} | {t['q_lambda_mean']:.2f} "
                     f"| {p} | {said[t['significant_at_0.05']]} "
                     f"| {t['paper']} | {said[t['agrees_with_paper']]} |")
    lines += ["", f"Reward of the CQ(lambda) testing stage over Q(lambda)'s 25 trials: "
              f"{summary['improvement_reward_pct']:+.2f}% (the paper reports "
              f"{summary['paper_improvement_reward_pct']}%; its own stage means, 93.6 vs 50.4, "
              "would give +85.7%, so its definition of the figure is not the ratio of means).",
              "", f"## Threshold x skill ({summary['heatmap_runs_per_cell']} runs per cell): "
              "collaboration-stage reward / testing-stage reward / intervention rate", "",
              "| Lambda \\ skill | " + " | ".join(str(s) for s in SKILLS) + " |",
              "|---|" + "---|" * len(SKILLS)]
    for i, threshold in enumerate(THRESHOLDS):
        cells = heat[i * len(SKILLS):(i + 1) * len(SKILLS)]
        lines.append(f"| {threshold} | " + " | ".join(
            f"{c['collaboration_reward_mean']:.1f} / {c['testing_reward_mean']:.1f} / "
            f"{100 * c['intervention_rate_mean']:.0f}%"
            for c in cells) + " |")
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in summary["train_time_s"].items())
    lines += ["", f"Wall time {summary['wall_time_s']} s (training: {parts}).", ""]
    return "\n".join(lines)


REPRODUCTION = Reproduction(
    NAME, "paper 004: CQ(lambda) with a simulated human advisor vs Q(lambda), bag shaking", run,
    min_runs=2)  # the stages' t-tests
