"""``jaxmarl-lab reproduce cq-lambda-gridworld``: Tables 1-2 and Fig. 5-6 of paper 002.

Kartoun et al. (RA 2005), Sec. 4: model set I has two robots (robot 1 CQ(lambda) reading
robot 2, robot 2 plain Q(lambda)); model set II has three (robot 1 reads robots 2 and 3).
Every run trains all robots of a set for 100 episodes from the start (3, 2) to the target
(8, 11); each model set is one vmapped program over all runs. The measures are defined in
:mod:`jaxmarl_lab.metrics.convergence`; the hypotheses of Table 2 are tested with Welch's
t-test (the paper does not name its test).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from jaxmarl_lab.core.config import Resolved
from jaxmarl_lab.core.runner import train
from jaxmarl_lab.experiments.outputs import (output_dir, whole, write_csv,
                                             write_summary_json)
from jaxmarl_lab.experiments.reproductions import Reproduction
from jaxmarl_lab.metrics import convergence
from jaxmarl_lab.metrics.stats import agrees_with_paper, describe, improvement, welch
from jaxmarl_lab.viz.curves import learning_curves

NAME = "cq-lambda-gridworld"
DEFAULT_RUNS = 1000

#: The learner settings of the reproduction: the paper's parameters (Sec. 4), plus the
#: softmax schedule it leaves open (docs/gridworld.md explains the choice).
PAPER_LEARNER = {
    "id": "cq_lambda",
    "alpha0": 0.95,
    "gamma": 0.99,
    "lambda": 0.5,
    "n_episodes": 100,
    "near_window": 10,
    "learning_rate": "adaptive",
    "exploration": "softmax",
    "temperature": 0.2,
    "temperature_decay": 0.95,
    "temperature_min": 0.02,
    "steps_per_chunk": 500,
}

#: Table 1 of the paper: (model set, robot) -> (strategy, opt mean, opt std, near mean, near std)
PAPER_TABLE1 = {
    ("I", 1): ("CQ(lambda)", 56.8, 13.6, 37.7, 7.2),
    ("I", 2): ("Q(lambda)", 68.4, 14.0, 56.2, 10.1),
    ("II", 1): ("CQ(lambda)", 55.2, 14.1, 36.8, 6.5),
    ("II", 2): ("Q(lambda)", 68.9, 13.9, 56.2, 15.6),
    ("II", 3): ("Q(lambda)", 69.4, 14.4, 56.6, 11.2),
}

#: Table 2: (id, text, measure, (set, robot), (set, robot), paper p-value)
HYPOTHESES = [
    ("H1", "set I: optimality, robot 1 (CQ) vs robot 2 (Q)", "opt", ("I", 1), ("I", 2), 2.58e-5),
    ("H2", "set I: near optimality, robot 1 (CQ) vs robot 2 (Q)", "near", ("I", 1), ("I", 2),
     0.0),
    ("H3", "set II: optimality, robot 2 (Q) vs robot 3 (Q)", "opt", ("II", 2), ("II", 3), 0.643),
    ("H4", "set II: optimality, robot 1 (CQ) vs robot 2 (Q)", "opt", ("II", 1), ("II", 2),
     4.52e-6),
    ("H5", "set II: optimality, robot 1 (CQ) vs robot 3 (Q)", "opt", ("II", 1), ("II", 3),
     6.59e-7),
    ("H6", "set II: near optimality, robot 2 (Q) vs robot 3 (Q)", "near", ("II", 2), ("II", 3),
     0.824),
    ("H7", "set II: near optimality, robot 1 (CQ) vs robot 2 (Q)", "near", ("II", 1), ("II", 2),
     1.33e-15),
    ("H8", "set II: near optimality, robot 1 (CQ) vs robot 3 (Q)", "near", ("II", 1), ("II", 3),
     0.0),
    ("H9", "optimality of the CQ robot: set I vs set II", "opt", ("I", 1), ("II", 1), 0.81),
    ("H10", "near optimality of the CQ robot: set I vs set II", "near", ("I", 1), ("II", 1),
     0.436),
]

DEFINITIONS = """\
Definitions (paper 002, Sec. 3, as read here; see docs/gridworld.md):
- steps to converge to near optimality: the mean length, in steps, of a robot's last
  N_t = 10 training episodes;
- steps to converge to optimality: the first learning episode after which the robot's greedy
  path from (3, 2) is a 14-step shortest path and stays one after every later episode;
  a run still not there after its 100th episode counts as 101 (censored; counts below).
"""


#: what Table 1's numbers count: optimality is an episode index (censored at 101), near
#: optimality a mean episode length
UNITS = {"opt": "episodes", "near": "steps per episode"}


def model_set_config(num_agents: int, runs: int, quiet: bool) -> Resolved:
    """One model set; its seed is its robot count, so the two sets are independent samples."""
    return Resolved({
        "experiment": f"{NAME}-{num_agents}robots",
        "env": {"id": "gridworld", "num_agents": num_agents, "max_steps": 5000},
        "learner": dict(PAPER_LEARNER),
        "run": {"num_runs": runs, "seed": num_agents, "progress": not quiet},
    })


def _measures(state, window: int) -> dict[str, np.ndarray]:
    greedy = np.asarray(state.greedy_optimal)
    lengths = np.asarray(state.lengths)
    return {"opt": convergence.episodes_to_optimality(greedy),
            "near": convergence.near_optimality(lengths, window),
            "lengths": lengths, "greedy": greedy,
            # where each measure's values lie: episodes 1 .. n + 1 (n + 1: never optimal),
            # an episode's steps at least the shortest path's
            "bounds": {"opt": (1, greedy.shape[-1] + 1),
                       "near": (state.env.shortest_path_length, None)}}


def run(runs: int | None = None, out_root: Path = Path("runs"), quiet: bool = False) -> Path:
    runs = DEFAULT_RUNS if runs is None else REPRODUCTION.check_runs(runs)
    start = time.perf_counter()
    results, timings = {}, {}
    for label, n in (("I", 2), ("II", 3)):
        cfg = model_set_config(n, runs, quiet)
        t0 = time.perf_counter()
        result = train(cfg, run_dir=None, quiet=quiet)
        timings[label] = round(time.perf_counter() - t0, 2)
        results[label] = _measures(result.state, cfg.learner_options.near_window)
    with whole(output_dir(out_root, NAME)) as out:  # no half-written outputs

        table1 = []
        for (mset, robot), (strategy, p_opt, p_opt_sd, p_near, p_near_sd) in PAPER_TABLE1.items():
            res = results[mset]
            for measure, paper_mean, paper_std in (("opt", p_opt, p_opt_sd),
                                                   ("near", p_near, p_near_sd)):
                d = describe(res[measure][:, robot - 1], bounds=res["bounds"][measure])
                # optimality's censored runs; near optimality (a mean length) has none
                never = (int((res["opt"][:, robot - 1] > res["greedy"].shape[-1]).sum())
                         if measure == "opt" else None)
                table1.append({
                    "model_set": mset, "robot": robot, "strategy": strategy,
                    "measure": "optimality" if measure == "opt" else "near_optimality",
                    "n_runs": d["n"], "mean": d["mean"], "std": d["std"],
                    "ci95_low": d["ci_low"], "ci95_high": d["ci_high"],
                    "paper_mean": paper_mean, "paper_std": paper_std,
                    "runs_never_optimal": never,
                    "unit": UNITS[measure],
                })
        table2 = [hypothesis_row(h, results[h[3][0]][h[2]][:, h[3][1] - 1],
                                 results[h[4][0]][h[2]][:, h[4][1] - 1]) for h in HYPOTHESES]
        write_csv(out / "tables" / "table1.csv", table1)
        write_csv(out / "tables" / "table2.csv", table2)

        ours = {m: improvement(results["I"][m][:, 1].mean(), results["I"][m][:, 0].mean())
                for m in ("opt", "near")}
        summary = {
            "reproduction": NAME,
            "runs": runs,
            "improvement_optimality_pct": ours["opt"],
            "improvement_near_optimality_pct": ours["near"],
            "paper_improvement_optimality_pct": 17.02,
            "paper_improvement_near_optimality_pct": 32.98,
            "hypotheses_agreeing_with_paper": sum(r["agrees_with_paper"] is True
                                                  for r in table2),
            "hypotheses_tested": sum(r["agrees_with_paper"] is not None for r in table2),
            "train_time_s": timings,
            "wall_time_s": round(time.perf_counter() - start, 2),
            "learner": PAPER_LEARNER,
        }
        write_summary_json(out / "summary.json", summary)
        (out / "tables" / "tables.md").write_text(_markdown(table1, table2, summary))
        _figures(results, out / "figures")
    return out


def hypothesis_row(hypothesis: tuple, x, y) -> dict:
    """One Table 2 row: Welch's test of ``x`` (the hypothesis's first robot) against ``y``.
    Our decision agrees with the paper's where both reject (in the same direction: the sign
    of the difference of the means, the paper's from its Table 1) or neither does; with no
    test (both samples one constant, p = NaN) there is no decision, and it is not counted."""
    hid, text, measure, a, b, paper_p = hypothesis
    test = welch(x, y)
    rejected = None if math.isnan(test["p"]) else bool(test["p"] < 0.05)
    column = 1 if measure == "opt" else 3
    paper_diff = PAPER_TABLE1[a][column] - PAPER_TABLE1[b][column]
    agrees = agrees_with_paper(test["p"], float(np.mean(x) - np.mean(y)), paper_p < 0.05,
                               paper_diff)
    return {"hypothesis": hid, "null_hypothesis": f"no difference: {text}",
            "mean_a": float(np.mean(x)), "mean_b": float(np.mean(y)),
            "t": test["t"], "df": test["df"], "p_value": test["p"], "rejected_at_0.05": rejected,
            "paper_p_value": paper_p, "paper_rejected": paper_p < 0.05,
            "paper_mean_a": PAPER_TABLE1[a][column], "paper_mean_b": PAPER_TABLE1[b][column],
            "agrees_with_paper": agrees}


def _p(p: float) -> str:  # p = 0: below float64's range (a p-value is never 0)
    return "-" if math.isnan(p) else ("< 1e-300" if p == 0 else f"{p:.3g}")


def _paper_p(p: float) -> str:
    """The paper's p-value as it prints it: "0" for H2 and H8 (rounded, not below 1e-300)."""
    return "0 (as printed)" if p == 0 else _p(p)


def _t(t: float) -> str:
    return "-" if math.isnan(t) else f"{t:.2f}"


def _markdown(table1, table2, summary) -> str:
    lines = [f"# {NAME}: paper 002 Tables 1-2, {summary['runs']} runs per model set", "",
             DEFINITIONS, "## Table 1: steps to converge (ours, "
             f"{summary['runs']} runs, vs the paper's 50)", "",
             "| set | robot | strategy | measure | ours mean / std | ours 95% CI | paper mean / "
             "std | never optimal |", "|---|---|---|---|---|---|---|---|"]
    for r in table1:
        lines.append(
            f"| {r['model_set']} | {r['robot']} | {r['strategy']} | {r['measure']} "
            f"({r['unit']}) | "
            f"{r['mean']:.1f} / {r['std']:.1f} | [{r['ci95_low']:.1f}, {r['ci95_high']:.1f}] | "
            f"{r['paper_mean']} / {r['paper_std']} | "
            f"{'-' if r['runs_never_optimal'] is None else r['runs_never_optimal']} |")
    lines += ["", "Improvement of CQ(lambda) over Q(lambda), model set I (fewer steps): "
              f"optimality {summary['improvement_optimality_pct']:.2f}% (paper 17.02%), "
              f"near optimality {summary['improvement_near_optimality_pct']:.2f}% "
              "(paper 32.98%).", "", "## Table 2: hypotheses (Welch t-test, two-sided)", "",
              "| id | null hypothesis | t | p (ours) | rejected | p (paper) | rejected (paper) "
              "| agrees |", "|---|---|---|---|---|---|---|---|"]
    said = {True: "yes", False: "no", None: "no test"}
    for r in table2:
        lines.append(
            f"| {r['hypothesis']} | {r['null_hypothesis']} | {_t(r['t'])} | {_p(r['p_value'])} "
            f"| {said[r['rejected_at_0.05']]} | {_paper_p(r['paper_p_value'])} | "
            f"{said[r['paper_rejected']]} | {said[r['agrees_with_paper']]} |")
    lines += ["", f"{summary['hypotheses_agreeing_with_paper']} of the "
              f"{summary['hypotheses_tested']} decisions tested agree with the paper's (the "
              "same decision, and where both reject, a difference in the same direction)", ""]
    return "\n".join(lines)


def _figures(results, folder: Path) -> None:
    panels, greedy_panels = [], []
    for label, n in (("I", 2), ("II", 3)):
        res = results[label]
        names = ["robot 1 CQ(λ)"] + [f"robot {i + 1} Q(λ)" for i in range(1, n)]
        fig = {"I": 5, "II": 6}[label]  # the paper's figure of one run of the set
        panels.append({"title": f"model set {label} ({n} robots; cf. paper Fig. {fig})",
                       "curves": [(names[i], res["lengths"][:, i]) for i in range(n)]})
        greedy_panels.append({"title": f"model set {label} ({n} robots)",
                              "curves": [(names[i], res["greedy"][:, i]) for i in range(n)]})
    learning_curves(panels, folder / "convergence.png", "steps per episode", logy=True,
                    hline=14, bounds=(14, None))  # no episode is shorter than the optimum
    learning_curves(greedy_panels, folder / "greedy_optimal.png",
                    "share of runs with an optimal greedy path")


REPRODUCTION = Reproduction(NAME, "paper 002 Tables 1-2 and Fig. 5-6: CQ(lambda) vs Q(lambda)",
                            run, min_runs=2)  # Table 2's t-tests
