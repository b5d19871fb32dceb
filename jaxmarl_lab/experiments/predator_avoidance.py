"""``jaxmarl-lab reproduce predator-avoidance``: paper 000, Sec. VI (La, Lim, Sheng).

Cooperative (eq. 7, Algorithm 1) against independent (eq. 6) Q-learning of 15 prey robots,
with one and with two predators: four programs of ``runs`` independent training runs (the
paper showed one), the world re-randomised every episode and the tables kept
(:data:`EPISODES`). Per episode and condition:

* success: the share of runs in which every active prey held the same safe place at the
  episode's end and C(k) = 1 at every iteration of the predator phase (Wilson 95% interval);
* the consensus fraction (share of prey on the most chosen safe place) at the end (t 95%
  interval, clipped to [0, 1]), and the share of runs connected through the predator phase
  (Wilson 95% interval);
* the mean global reward R = sum_i r_i over the predator phase.

Figures: success per episode (both learners, both cases); C, T, R, mean dQ and A over the
iterations of episode 3 for both learners (Fig. 16-20, one predator; mean over runs with a
95% band); trajectories and speed profiles of episodes 1 and 3 of run 0 of the cooperative,
one-predator case (Fig. 8/9, replayed alone) and an animation of its episode 3.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from jaxmarl_lab.core.config import Resolved, read_yaml
from jaxmarl_lab.core.runner import init_states, train
from jaxmarl_lab.experiments.outputs import (output_dir, whole, write_csv,
                                             write_summary_json)
from jaxmarl_lab.experiments.reproductions import Reproduction
from jaxmarl_lab.learners.tabular.cooperative_q import TRACE
from jaxmarl_lab.metrics.stats import describe, wilson_interval
from jaxmarl_lab.viz.curves import learning_curves
from jaxmarl_lab.viz.flocking import flock_gif, trajectory_figure

NAME = "predator-avoidance"
DEFAULT_RUNS = 256
#: episodes per learner: cooperative learning settles within ~10; the paper's claim about
#: independent learning is about 100
EPISODES = {"cooperative": 30, "independent": 100}
RECORD_EPISODE = 2  # 0-based: the paper's episode 3 (Fig. 16-20)
CONFIG = Path(__file__).resolve().parents[2] / "configs" / "predator_cooperative_q.yaml"
LEARNERS = {"cooperative": "cooperative_q", "independent": "independent_q"}
#: what the paper reports (Sec. VI-A, VI-C), beside what we measure
PAPER = {
    ("cooperative", 1): "all prey agree from episode 3 (Fig. 9); C = 1 kept after 3 episodes",
    ("cooperative", 2): "all prey agree after 5 episodes (Fig. 11)",
    ("independent", 1): "connectivity not kept even after 100 episodes (Fig. 16)",
    ("independent", 2): "-",
}
PAPER_REWARD = 62.0  # maximum global reward, reached after ~2000 iterations (Fig. 18)


def _config(learner: str, predators: int, runs: int, seed: int, quiet: bool,
            episodes: int | None = None) -> Resolved:
    data = read_yaml(CONFIG)
    data["experiment"] = f"{NAME}-{learner}-{predators}p"
    data["env"] = {**data["env"], "n_predators": predators}
    section = {k: v for k, v in data["learner"].items()
               if learner == "cooperative" or k not in ("w", "aggregate", "share")}
    data["learner"] = {**section, "id": LEARNERS[learner],
                       "n_episodes": episodes or EPISODES[learner],
                       "record_episode": RECORD_EPISODE}
    data["run"] = {"num_runs": runs, "seed": seed, "progress": not quiet}
    return Resolved(data)


def _episode_rows(state, learner: str, predators: int) -> list[dict]:
    success = np.asarray(state.success)
    consensus = np.asarray(state.consensus)
    connected = np.asarray(state.connected_through)
    reward = np.asarray(state.mean_reward)
    runs = success.shape[0]
    rows = []
    for e in range(success.shape[1]):
        low, high = wilson_interval(int(success[:, e].sum()), runs)
        linked = wilson_interval(int(connected[:, e].sum()), runs)
        c = describe(consensus[:, e], bounds=(0.0, 1.0))  # a share of the prey
        r = describe(reward[:, e])
        rows.append({"learner": learner, "predators": predators, "episode": e + 1,
                     "runs": runs, "success": float(success[:, e].mean()),
                     "success_ci95_low": low, "success_ci95_high": high,
                     "consensus_mean": c["mean"], "consensus_ci95_low": c["ci_low"],
                     "consensus_ci95_high": c["ci_high"],
                     "connected": float(connected[:, e].mean()),
                     "connected_ci95_low": linked[0], "connected_ci95_high": linked[1],
                     "global_reward_mean": r["mean"], "global_reward_ci95_low": r["ci_low"],
                     "global_reward_ci95_high": r["ci_high"]})
    return rows


def _first_episode(rows: list[dict], key: str, level: float) -> int | None:
    return next((r["episode"] for r in rows if r[key] >= level), None)


def _claims(results: dict) -> list[dict]:
    """Paper claim beside ours, per condition."""
    claims = []
    for (learner, predators), rows in results.items():
        claims.append({
            "learner": learner, "predators": predators,
            "first_episode_consensus_0.95": _first_episode(rows, "consensus_mean", 0.95),
            "first_episode_success_0.5": _first_episode(rows, "success", 0.5),
            "success_episode_3": rows[2]["success"], "success_episode_5": rows[4]["success"],
            "success_last": rows[-1]["success"], "consensus_last": rows[-1]["consensus_mean"],
            "global_reward_last": rows[-1]["global_reward_mean"],
            "paper": PAPER[(learner, predators)]})
    return claims


def _trajectories(quiet: bool, out: Path) -> None:
    """Episodes 1-3 of run 0 (cooperative, one predator), replayed alone."""
    cfg = _config("cooperative", 1, 1, 0, quiet)
    learner = cfg.learner_spec.learner
    step = jax.jit(learner.episode_frames)
    state = init_states(cfg)
    for episode in range(1, 4):
        state, frames = step(state)
        frames = {k: np.asarray(v)[..., 0] for k, v in frames.items()}
        if episode in (1, 3):
            trajectory_figure(frames, out / f"trajectories_episode{episode}.png",
                              f"cooperative Q-learning, episode {episode} (run 0)")
    flock_gif(frames, out / "flock_episode3.gif")


#: the range of each episode-3 measure, which clips its band: C is a share, T (changes of
#: neighbours), R (a sum of min(|N_i|, 6)) and A (a sum of a + 1) are never negative
RANGES = {"connectivity": (0.0, 1.0), "topology": (0.0, None), "global_reward": (0.0, None),
          "action_sum": (0.0, None)}


def _figures(states: dict, out: Path) -> None:
    panels = []
    for predators in (1, 2):
        curves = [(learner, np.asarray(state.success, float))
                  for (learner, p), state in states.items() if p == predators]
        panels.append({"title": f"{predators} predator{'s' * (predators > 1)}",
                       "curves": curves})
    learning_curves(panels, out / "success_per_episode.png",
                    "share of runs: all agree and connected")
    names = {"connectivity": "C (eq. 11)", "topology": "T (Algorithm 2)",
             "global_reward": "R = sum r_i", "mean_delta_q": "mean dQ",
             "action_sum": "A (eq. 19)"}
    panels = []
    for k, key in enumerate(TRACE[:5]):
        curves = [(learner, np.asarray(state.trace)[:, :, k])
                  for (learner, p), state in states.items() if p == 1]
        panels.append({"title": names[key], "curves": curves, "ylabel": names[key],
                       "bounds": RANGES.get(key)})
    learning_curves(panels, out / "episode3_measures.png", "", xlabel="iteration of episode 3",
                    sharey=False)


def run(runs: int | None = None, out_root: Path = Path("runs"), quiet: bool = False,
        episodes: int | None = None) -> Path:
    """Everything above into a fresh output folder; ``episodes`` (>= 5) replaces
    :data:`EPISODES` for both learners (tests use fewer)."""
    runs = DEFAULT_RUNS if runs is None else runs
    start = time.perf_counter()
    results, states, timings = {}, {}, {}
    for seed, (learner, predators) in enumerate(
            [(a, p) for p in (1, 2) for a in ("cooperative", "independent")]):
        t0 = time.perf_counter()
        cfg = _config(learner, predators, runs, seed, quiet, episodes)
        state = train(cfg, quiet=quiet).state
        timings[f"{learner}_{predators}p"] = round(time.perf_counter() - t0, 2)
        states[(learner, predators)] = state
        results[(learner, predators)] = _episode_rows(state, learner, predators)

    with whole(output_dir(out_root, NAME)) as out:  # no half-written outputs
        write_csv(out / "tables" / "episodes.csv", [r for rows in results.values() for r in rows])
        claims = _claims(results)
        write_csv(out / "tables" / "claims.csv", claims)
        trace = {}
        for learner in LEARNERS:
            t = np.asarray(states[(learner, 1)].trace)
            attack = slice(int(_config(learner, 1, 1, 0, True).build_env()[1].attack_step), None)
            trace[learner] = {"global_reward_max": float(t[:, :, 2].mean(0).max()),
                              "global_reward_predator_phase": float(t[:, attack, 2].mean()),
                              "mean_abs_delta_q_first_100": float(np.abs(t[:, attack, 3][:, :100])
                                                                  .mean()),
                              "mean_abs_delta_q_last_100": float(np.abs(t[:, -100:, 3]).mean())}
        _figures(states, out / "figures")
        _trajectories(quiet, out / "figures")
        summary = {"reproduction": NAME, "runs": runs, "episodes": episodes or EPISODES,
                   "claims": claims,
                   "episode3": trace, "paper_global_reward": PAPER_REWARD,
                   "train_time_s": timings, "wall_time_s": round(time.perf_counter() - start, 2),
                   "config": str(CONFIG.name)}
        write_summary_json(out / "summary.json", summary)
        (out / "report.md").write_text(_markdown(summary, results))
    return out


def _fmt(x, digits=2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _markdown(summary: dict, results: dict) -> str:
    shown = min(10, min(len(rows) for rows in results.values()))
    episodes = summary["episodes"]
    if isinstance(episodes, dict):
        episodes = ", ".join(f"{n} {learner}" for learner, n in episodes.items())
    lines = [f"# {NAME}: paper 000, {summary['runs']} runs per condition, episodes: "
             f"{episodes}", "",
             "Success: every prey on one safe place at the episode's end and C = 1 through the "
             "predator phase (share of runs).", "",
             "| learner | predators | first episode consensus >= 0.95 | first episode success "
             ">= 0.5 | success ep. 3 | success ep. 5 | success last | consensus last | "
             "the paper |", "|---|---|---|---|---|---|---|---|---|"]
    for c in summary["claims"]:
        lines.append(f"| {c['learner']} | {c['predators']} | "
                     f"{c['first_episode_consensus_0.95'] or 'never'} | "
                     f"{c['first_episode_success_0.5'] or 'never'} | "
                     f"{_fmt(c['success_episode_3'])} | {_fmt(c['success_episode_5'])} | "
                     f"{_fmt(c['success_last'])} | {_fmt(c['consensus_last'])} | "
                     f"{c['paper']} |")
    lines += ["", "## Episode 3, one predator (Fig. 16-20)", "",
              "| learner | max mean R | mean R, predator phase | abs(mean dQ) (the robots' "
              "mean, eq. 14), first 100 predator iterations | last 100 |", "|---|---|---|---|---|"]
    for learner, t in summary["episode3"].items():
        lines.append(f"| {learner} | {t['global_reward_max']:.1f} | "
                     f"{t['global_reward_predator_phase']:.1f} | "
                     f"{t['mean_abs_delta_q_first_100']:.3f} | "
                     f"{t['mean_abs_delta_q_last_100']:.3f} |")
    lines += ["", f"The paper: a global reward of {summary['paper_global_reward']:.0f} after "
              "about 2000 iterations with cooperative learning, none stable with independent "
              "learning; the mean dQ of cooperative learning goes to 0.", "",
              f"## Success per episode (first {shown}) [Wilson 95% CI]", "",
              "| learner | predators | " + " | ".join(str(e) for e in range(1, shown + 1))
              + " |", "|---|---|" + "---|" * shown]
    for (learner, predators), rows in results.items():
        lines.append(f"| {learner} | {predators} | " + " | ".join(
            f"{r['success']:.2f} [{r['success_ci95_low']:.2f}, {r['success_ci95_high']:.2f}]"
            for r in rows[:shown]) + " |")
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in summary["train_time_s"].items())
    lines += ["", f"Wall time {summary['wall_time_s']} s (training: {parts}).", ""]
    return "\n".join(lines)


REPRODUCTION = Reproduction(
    NAME, "paper 000: cooperative vs independent Q-learning, 15 prey, 1 and 2 predators", run)
