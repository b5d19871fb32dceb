"""The command line: a smoke run of every subcommand, resume refusals, and no directory left
by a failed start. Bad input (one sentence, exit 2, nothing written): test_bad_input.py."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from jaxmarl_lab.cli import main
from conftest import ROOT

CONFIG = f"{ROOT}/configs/gridworld_cq_lambda.yaml"
TINY = ["learner.n_episodes=4", "learner.steps_per_chunk=200", "run.num_runs=2",
        "run.checkpoint_every=1"]


def test_train_resume_evaluate_smoke(tmp_path, capsys):
    out = tmp_path / "runs"
    args = ["train", CONFIG, *TINY, f"run.out_dir={out}", "run.name=smoke", "--quiet"]
    assert main(args + ["run.max_chunks=2"]) == 0
    run_dir = out / "gridworld_cq_lambda" / "smoke"
    assert json.loads((run_dir / "summary.json").read_text())["finished"] is False
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0  # the cap is kept
    assert "run.max_chunks = 2 (a resume keeps the run's unless given) is reached at chunk " \
        "2" in capsys.readouterr().err
    assert main(["train", "--resume", str(run_dir), "run.max_chunks=null", "--quiet"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] is True
    assert main(["train", "--resume", str(run_dir), "learner.gamma=0.5"]) == 2
    assert "only run.* keys" in capsys.readouterr().err
    assert main(["train", "--resume", str(run_dir), "run.num_runs=3"]) == 2
    assert "sets the runs the checkpoint holds" in capsys.readouterr().err
    assert main(["evaluate", str(run_dir), "--episodes", "3"]) == 0
    ev = json.loads((run_dir / "summary.json").read_text())["evaluation"]
    assert ev["episodes_per_run"] == 3 and len(ev["agents"]) == 2
    assert ev["seed"] == 12345  # the default test scenarios, said (an entry keys the env only)
    assert 0.0 <= ev["agents"][0]["success_rate"] <= 1.0
    assert main(["evaluate", str(run_dir), "--episodes", "2", "--max-steps", "20"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert set(summary["evaluations"]) == {"default", "max_steps=20"}  # not one over the other
    assert main(["evaluate", str(run_dir), "--max-steps", "20", "max_steps=50"]) == 2
    assert "--max-steps 20 and the override max_steps= are not allowed together" in \
        capsys.readouterr().err
    ev = summary["evaluation"]
    # a resume of the finished run trains nothing, so its evaluation still holds
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0
    assert json.loads((run_dir / "summary.json").read_text())["evaluation"] == ev
    # the same name twice is refused before anything is written
    assert main(args) == 2
    capsys.readouterr()
    # a NaN before the first checkpoint: exit 3, and the message says nothing was kept
    assert main(["train", CONFIG, *TINY, f"run.out_dir={out}", "run.name=nan", "--quiet",
                 "env.reward_target=3e38", "run.checkpoint_every=100"]) == 3
    assert "before its first checkpoint, so there is nothing to resume" in \
        capsys.readouterr().err
    assert not (out / "gridworld_cq_lambda" / "nan").exists()


@pytest.mark.slow
def test_reproduce_smoke(tmp_path):
    assert main(["reproduce", "cq-lambda-gridworld", "--runs", "3", "--out", str(tmp_path),
                 "--quiet"]) == 0
    (out,) = (tmp_path / "reproduce" / "cq-lambda-gridworld").iterdir()
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {"summary.json", "tables/table1.csv", "tables/table2.csv", "tables/tables.md",
            "figures/convergence.png", "figures/greedy_optimal.png"} <= names
    assert (out / "tables" / "table2.csv").read_text().count("\n") == 11
    assert "17.02" in (out / "tables" / "tables.md").read_text()
    # 3 runs: t intervals that would leave the measures' ranges are cut to them
    import csv
    from jaxmarl_lab.experiments.cq_lambda_gridworld import PAPER_LEARNER
    cap = PAPER_LEARNER["n_episodes"] + 1
    with open(out / "tables" / "table1.csv") as f:
        for row in csv.DictReader(f):
            low, high = float(row["ci95_low"]), float(row["ci95_high"])
            if row["measure"] == "optimality":
                assert 1 <= low <= float(row["mean"]) <= high <= cap, row
            else:
                assert 14 <= low <= float(row["mean"]) <= high, row


def test_list_and_module_entry_point():
    proc = subprocess.run([sys.executable, "-m", "jaxmarl_lab", "list"], capture_output=True,
                          text=True, cwd=ROOT, check=True)
    for name in ("gridworld", "q_lambda", "cq_lambda", "cq-lambda-gridworld"):
        assert name in proc.stdout
    assert "configs/gridworld_cq_lambda.yaml" in proc.stdout


def test_runs_started_together_get_their_own_directories(tmp_path):
    from jaxmarl_lab.core.config import load_config
    from jaxmarl_lab.core.runner import new_run_dir

    cfg = load_config(CONFIG, [*TINY, f"run.out_dir={tmp_path}"])
    first, second = new_run_dir(cfg), new_run_dir(cfg)  # the same second, most likely
    assert first != second and first.is_dir() and second.is_dir()


def test_failed_start_leaves_no_directory(tmp_path, monkeypatch):
    import jaxmarl_lab.core.runner as runner

    def boom(*args, **kwargs):
        raise RuntimeError("simulated crash before the first checkpoint")

    monkeypatch.setattr(runner, "init_states", boom)

    def fails(out, *more):
        with pytest.raises(RuntimeError):
            main(["train", CONFIG, *TINY, f"run.out_dir={out}", "--quiet", *more])

    fails(tmp_path / "new" / "runs")  # what the run made is removed, up to its out_dir
    assert list(tmp_path.iterdir()) == []
    other = tmp_path / "runs" / "gridworld_cq_lambda" / "other"
    other.mkdir(parents=True)
    fails(tmp_path / "runs", "run.name=a")  # what was there before stays
    fails(tmp_path / "runs")
    assert [p.name for p in (tmp_path / "runs" / "gridworld_cq_lambda").iterdir()] == ["other"]
    # an experiment name that leads out of out_dir is refused before anything is made,
    # whether out_dir was there or not
    (tmp_path / "mine").mkdir()
    for out, name in ((tmp_path / "runs", "../mine"), (tmp_path / "new" / "runs", "../../mine")):
        assert main(["train", CONFIG, *TINY, f"run.out_dir={out}", "--quiet",
                     f"experiment={name}"]) == 2
    assert (tmp_path / "mine").is_dir() and list((tmp_path / "mine").iterdir()) == []
    assert not (tmp_path / "new").exists()



@pytest.mark.slow
def test_an_interrupt_says_where_to_resume_or_that_nothing_was_kept(tmp_path, monkeypatch,
                                                                   capsys):
    """Ctrl-C: exit 130 and the run directory to resume, or, before the first checkpoint,
    that there is nothing to resume (the directory is removed)."""
    import jaxmarl_lab.core.runner as runner
    from jaxmarl_lab.core.config import Resolved

    real_train = runner.train

    def interrupted(after_chunks):
        def fake(cfg, run_dir=None, *args, **kwargs):
            if after_chunks and not kwargs.get("resume"):
                real_train(Resolved({**cfg.data, "run": {**cfg.data["run"],
                                                         "max_chunks": after_chunks}}),
                           run_dir, *args, **kwargs)
            raise KeyboardInterrupt
        return fake

    out = tmp_path / "runs"
    args = ["train", CONFIG, *TINY, f"run.out_dir={out}", "--quiet"]
    monkeypatch.setattr(runner, "train", interrupted(0))
    assert main(args + ["run.name=early"]) == 130
    err = capsys.readouterr().err
    assert "interrupted before the first checkpoint: there is nothing to resume" in err
    assert not (out / "gridworld_cq_lambda" / "early").exists()
    monkeypatch.setattr(runner, "train", interrupted(1))
    assert main(args + ["run.name=late"]) == 130
    run_dir = out / "gridworld_cq_lambda" / "late"
    assert f"interrupted: resume with jaxmarl-lab train --resume {run_dir}" in \
        capsys.readouterr().err
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 130
    assert f"train --resume {run_dir}" in capsys.readouterr().err


@pytest.fixture
def sigterm_default():
    """SIGTERM as a fresh process has it (SIG_DFL), whatever started the tests."""
    before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    signal.signal(signal.SIGTERM, before)


def _terminate_in_the_first_chunk(monkeypatch, times: int):
    """SIGTERM ``times`` times while the first chunk's metrics are written."""
    import jaxmarl_lab.core.runner as runner

    real, sent = runner.metric_rows, []

    def terminate(*args):
        if not sent:
            for _ in range(times):
                sent.append(os.kill(os.getpid(), signal.SIGTERM))
        return real(*args)
    monkeypatch.setattr(runner, "metric_rows", terminate)


def test_a_sigterm_checkpoints_the_chunk_in_flight_then_stops(tmp_path, monkeypatch, capsys,
                                                            sigterm_default):
    """A scheduler's SIGTERM (a time limit, a preemption): the chunk in flight is
    checkpointed even between checkpoints, exit 130 and where to resume; the resume ends
    as the run that was never stopped. The handler is given back afterwards."""
    args = ["train", CONFIG, *TINY, "run.checkpoint_every=100", f"run.out_dir={tmp_path}",
            "--quiet"]
    assert main(args + ["run.name=whole"]) == 0
    capsys.readouterr()
    _terminate_in_the_first_chunk(monkeypatch, 1)
    assert main(args + ["run.name=cut"]) == 130
    run = tmp_path / "gridworld_cq_lambda" / "cut"
    err = capsys.readouterr().err
    assert "terminated: stopping once the chunk in flight is checkpointed" in err, err
    assert f"interrupted: resume with jaxmarl-lab train --resume {run}" in err, err
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()] == ["1"]
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 1
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--quiet"]) == 0

    def kept(run_dir):  # the summary and every metrics line, wall times and rates aside
        summary = json.loads((run_dir / "summary.json").read_text())
        lines = [json.loads(line) for line in
                 (run_dir / "metrics.jsonl").read_text().splitlines()]
        return ({k: v for k, v in summary.items() if not k.endswith(("_s", "_per_s"))},
                [{k: v for k, v in line.items() if k != "wall_time"} for line in lines])
    assert kept(run) == kept(tmp_path / "gridworld_cq_lambda" / "whole")


def test_a_second_sigterm_waits_for_the_checkpoint_too(tmp_path, monkeypatch, capsys,
                                                      sigterm_default):
    """A scheduler may send SIGTERM twice (to the step and through srun, or early with
    --signal and at the limit): the second does not cut the chunk in flight short either,
    and the message is said once."""
    _terminate_in_the_first_chunk(monkeypatch, 2)
    assert main(["train", CONFIG, *TINY, "run.checkpoint_every=100", f"run.out_dir={tmp_path}",
                 "run.name=r", "--quiet"]) == 130
    err = capsys.readouterr().err
    assert err.count("terminated: stopping once the chunk in flight is checkpointed") == 1, err
    run = tmp_path / "gridworld_cq_lambda" / "r"
    assert f"interrupted: resume with jaxmarl-lab train --resume {run}" in err, err
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()] == ["1"]


def _terminate_in_the_first_save(monkeypatch):
    """SIGTERM while the first checkpoint is written (with run.checkpoint_every=100, the
    last chunk's)."""
    import jaxmarl_lab.core.runner as runner

    real, sent = runner._save, []

    def terminate(*args):
        if not sent:
            sent.append(os.kill(os.getpid(), signal.SIGTERM))
        return real(*args)
    monkeypatch.setattr(runner, "_save", terminate)


def test_a_sigterm_in_the_last_chunk_stops_too(tmp_path, monkeypatch, capsys, sigterm_default):
    """A SIGTERM during the last chunk (here its save) stops once that chunk is kept, as
    in any other: it was swallowed, so a sweep or study went on to its next group until
    the SIGKILL. The resume of the finished run writes its summary."""
    args = ["train", CONFIG, *TINY, "run.checkpoint_every=100", f"run.out_dir={tmp_path}",
            "--quiet"]
    assert main(args + ["run.name=whole"]) == 0
    whole = tmp_path / "gridworld_cq_lambda" / "whole"
    chunks = json.loads((whole / "summary.json").read_text())["chunks"]
    capsys.readouterr()
    _terminate_in_the_first_save(monkeypatch)
    assert main(args + ["run.name=cut"]) == 130
    run = tmp_path / "gridworld_cq_lambda" / "cut"
    assert f"interrupted: resume with jaxmarl-lab train --resume {run}" in \
        capsys.readouterr().err
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()] == \
        [str(chunks)]
    assert not (run / "summary.json").exists()
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--quiet"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["finished"] is True and summary["chunks"] == chunks


def test_a_sigterm_stops_any_command_as_a_ctrl_c_does(monkeypatch, capsys, sigterm_default):
    import jaxmarl_lab.cli as cli

    def terminated(args):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("the SIGTERM did not stop the command")
    monkeypatch.setitem(cli.COMMANDS, "list", terminated)
    assert main(["list"]) == 130
    assert capsys.readouterr().err == "interrupted\n"
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_the_command_exits_130_without_the_interpreter_teardown():
    """``entry`` ends an interrupted command with os._exit(130) after flushing (teardown
    with orbax's or XLA's threads cut mid-work printed tracebacks or crashed, exit 139)."""
    code = ("import atexit, jaxmarl_lab.cli as cli\n"
            "atexit.register(lambda: print('teardown ran'))\n"
            "def interrupted():\n    print('said', end='')\n    return 130\n"
            "cli.main = interrupted\ncli.entry()\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 130 and proc.stdout == "said"

def test_resume_refuses_keys_that_change_what_was_trained(tmp_path, capsys):
    """Refused: keys that change the checkpointed state's shapes (learner.n_episodes sizes
    the episode records), keys whose value the state holds and training never changes
    (learner.gamma: the restore would undo it), the runs. Allowed, taking effect and
    recorded in resumes.jsonl: an option rebuilt from the config (learner.exploration)."""
    import shutil

    from jaxmarl_lab.core import checkpoint
    from jaxmarl_lab.core.runner import init_states, load_run_config

    assert main(["train", CONFIG, *TINY, "run.max_chunks=1", f"run.out_dir={tmp_path}",
                 "run.name=r", "--quiet"]) == 0
    run = tmp_path / "gridworld_cq_lambda" / "r"
    capsys.readouterr()
    for override, says in (("learner.gamma=0.5", "held in the checkpointed TrainState "
                            "('hyper.gamma', unchanged by training)"),
                           ("learner.n_episodes=9", "changes the shape of the checkpointed "
                            "TrainState ('lengths' int32[2, 2, 4] -> int32[2, 2, 9])"),
                           ("run.num_runs=5", "sets the runs"), ("run.seed=7", "sets the runs")):
        assert main(["train", "--resume", str(run), override, "--quiet"]) == 2, override
        err = capsys.readouterr().err.strip()
        assert f"override '{override}' is not allowed when resuming" in err, err
        assert says in err and len(err.splitlines()) == 1, err
    assert not (run / "resumes.jsonl").exists()
    shutil.copytree(run, tmp_path / "changed")
    assert main(["train", "--resume", str(run), "run.max_chunks=2", "--quiet"]) == 0
    assert main(["train", "--resume", str(tmp_path / "changed"), "run.max_chunks=2",
                 "learner.exploration=epsilon_greedy", "--quiet"]) == 0
    record = [json.loads(x) for x in (tmp_path / "changed" / "resumes.jsonl").open()]
    assert record == [{"chunk": 1, "changed": {"learner.exploration": ["softmax",
                                                                       "epsilon_greedy"],
                                               "run.max_chunks": [1, 2]}}]
    cfg = load_run_config(tmp_path / "changed")
    assert cfg.data["learner"]["exploration"] == "epsilon_greedy"

    def q(run_dir):
        c = load_run_config(run_dir)
        state, meta = checkpoint.restore(checkpoint.manager(run_dir / "checkpoints", 5),
                                         init_states(c))
        assert meta["chunk"] == 2
        return np.asarray(state.q)

    assert not np.array_equal(q(run), q(tmp_path / "changed")), "the override had no effect"


@pytest.mark.parametrize("line, required", [
    ("evaluate", "run_dir"), ("heatmap", "kind, config"), ("render", "env, --out"),
    ("train-brax", "config")])
def test_usage_errors_do_not_call_the_overrides_required(line, required, capsys):
    assert main(line.split()) == 2
    assert capsys.readouterr().err.strip().endswith(f"the following arguments are required: "
                                                    f"{required}")


@pytest.mark.parametrize("line, said", [
    ("sweep s.yaml", "interrupted before the sweep started training"),  # else it says
    ("heatmap scalability s.yaml", "interrupted: the same command goes on from the models"),
    ("reproduce collective-transport", "interrupted: the same command goes on from the models"),
    ("reproduce --runs 3 collective-transport", "interrupted: the same command goes on"),
    ("reproduce cq-lambda-gridworld", "interrupted\n")])  # in memory: nothing to go on from
def test_an_interrupt_says_how_to_go_on(line, said, capsys, monkeypatch):
    import jaxmarl_lab.cli as cli

    def interrupt(args):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, line.split()[0], interrupt)
    assert main(line.split()) == 130
    assert capsys.readouterr().err.startswith(said)


def test_one_tested_env_is_one_evaluations_key():
    from jaxmarl_lab.experiments.evaluate import env_label

    same = [["env.num_agents=8", "failure_fraction=0.5"], ["failure_fraction=0.5", "num_agents=8"]]
    assert {env_label(o) for o in same} == {"failure_fraction=0.5,num_agents=8"}
    assert env_label(["env.max_steps=20"]) == env_label([], max_steps=20) == "max_steps=20"
    assert env_label([]) == "default"
    # a key written before they were sorted is read as the same env
    from jaxmarl_lab.experiments.evaluate import _same_label

    assert _same_label("num_agents=8,env.failure_fraction=0.5") == env_label(same[0])


def test_a_disk_error_before_the_first_checkpoint_offers_no_resume(tmp_path, monkeypatch,
                                                                   capsys):
    import errno

    import jaxmarl_lab.core.runner as runner

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner, "init_states", full_disk)
    assert main(["train", CONFIG, *TINY, f"run.out_dir={tmp_path}/runs", "--quiet"]) == 4
    err = capsys.readouterr().err
    assert err.startswith("error: No space left on device; it stopped the run before its "
                          "first checkpoint, so there is nothing to resume")
    assert "--resume" not in err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("line, said", [
    ("reproduce --help", ["jaxmarl-lab list", "default runs", "default: the reproduction's"]),
    ("evaluate --help", ["a run directory", "default 12345"]),
    ("render --help", ["default 0", "default 4500", "default 1"])])
def test_help_names_what_a_positional_takes_and_the_defaults(line, said, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(line.split())
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for fragment in said:
        assert fragment in text, (fragment, text)


@pytest.mark.parametrize("width, times", [(80, 1), (100, 2), (160, 2)])
def test_the_progress_line_fits_the_terminal(monkeypatch, width, times):
    """At 80 columns every field reads whole (the bar shrinks, the elapsed time goes): with
    a fixed 40-wide bar rich cut them to "1855…" and "0:00:…"."""
    import io
    import re
    import time

    from rich.console import Console

    from jaxmarl_lab.core import progress

    out = io.StringIO()
    monkeypatch.setattr(progress, "_console", lambda: Console(
        width=width, file=out, force_terminal=True, color_system=None))
    with progress.Progress(192000, "episodes", "gridworld_cq_lambda") as bar:
        bar.update(1000)
        time.sleep(0.2)
        bar.update(18552)
    line = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue().split("\r")[-1]).strip()
    assert "…" not in line and len(line) <= width, line
    assert re.search(r"18552/192000 episodes [\d,]+/s ", line), line
    assert len(re.findall(r"\d+:\d\d:\d\d", line)) == times, line  # ETA, and elapsed
