"""``jaxmarl-lab``: the command line.

    jaxmarl-lab list
    jaxmarl-lab train CONFIG [key=value ...]
    jaxmarl-lab train --resume RUN_DIR [run.key=value ...]
    jaxmarl-lab train-brax CONFIG [key=value ...]
    jaxmarl-lab sweep SWEEP.yaml [--out DIR] [--quiet]
    jaxmarl-lab sweep --resume SWEEP_DIR [--quiet]
    jaxmarl-lab evaluate RUN_DIR [--episodes N] [--max-steps T] [--seed S] [env overrides,
        e.g. num_agents=8]
    jaxmarl-lab reproduce NAME [--runs N] [--out DIR]
    jaxmarl-lab heatmap scalability|resilience STUDY.yaml [key=value ...] [--out DIR]
    jaxmarl-lab bench [--quick] [--json FILE] [--only TEXT] [--scaling PNG]
    jaxmarl-lab render ENV --out DIR [--seed S] [--steps N] [--episodes E] [key=value ...]

Bad input (config, overrides, paths) prints one ``error:`` line and exits 2 without a
traceback, before anything is written. A run stopped by a non-finite value exits 3; one
stopped by a failed write (a full disk, a lost mount) exits 4, also with one line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import traceback
from pathlib import Path

from jaxmarl_lab.core.errors import CheckpointError, ConfigError, Interrupted, NonFiniteError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit 2, like ours
        raise ConfigError(message)


def int_at_least(low: int, high: int = 2**31 - 1):
    """An argparse type: an integer of at least ``low`` and at most ``high`` (by default the
    int32 limit of the jitted counts it sets)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be at least {low}")
        if value > high:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be at most {high}")
        return value

    return parse


_positive_int = int_at_least(1)
#: a seed: jax.random.PRNGKey keeps 32 bits, so a larger seed would repeat a smaller one
_seed = int_at_least(0, 2**32 - 1)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxmarl-lab", description="Multi-robot learning in JAX: train, "
                     "evaluate, reproduce papers, benchmark.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list envs, learners, reproductions and configs")

    train = sub.add_parser("train", help="train from a config file, or resume a run")
    train.add_argument("config", nargs="?", help="YAML config file")
    train.add_argument("overrides", nargs="*", default=[],
                       help="key=value overrides, e.g. run.num_runs=4")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    train.add_argument("--quiet", action="store_true", help="no progress bar")

    tb = sub.add_parser("train-brax", help="train with brax's PPO or SAC (configs/brax/)")
    tb.add_argument("config", help="YAML config file with algorithm: ppo or sac")
    tb.add_argument("overrides", nargs="*", default=[],
                    help="key=value overrides, e.g. train.num_envs=64")
    tb.add_argument("--quiet", action="store_true", help="no progress bar and no eval lines")

    sw = sub.add_parser("sweep", help="train a grid of configs x seeds (configs/sweeps/)")
    sw.add_argument("sweep", nargs="?", help="YAML sweep file")
    sw.add_argument("--out", metavar="DIR", help="the sweep directory (default: "
                    "runs/sweep-<name>-<time>)")
    sw.add_argument("--resume", metavar="SWEEP_DIR", help="continue an interrupted sweep")
    sw.add_argument("--quiet", action="store_true", help="no progress bars")

    ev = sub.add_parser("evaluate", help="greedy evaluation of a run's latest checkpoint")
    ev.add_argument("run_dir", help="a run directory that train wrote, e.g. "
                    "runs/EXPERIMENT/NAME")
    ev.add_argument("--episodes", type=_positive_int, default=100,
                    help="greedy episodes per run (default 100)")
    ev.add_argument("--max-steps", type=_positive_int, default=None,
                    help="the episodes' step limit (default: the env's max_steps)")
    ev.add_argument("overrides", nargs="*", default=[],
                    help="env options to test under, e.g. num_agents=8 failure_fraction=0.5")
    ev.add_argument("--seed", type=_seed, default=12345, help="seed of the test scenarios "
                    "(default 12345)")

    rep = sub.add_parser("reproduce", help="reproduce a paper's tables and figures")
    rep.add_argument("name", help="the reproduction, e.g. cq-lambda-gridworld (jaxmarl-lab "
                     "list names them all)")
    rep.add_argument("--runs", type=_positive_int, default=None, help="independent runs "
                     "(default: the reproduction's own, e.g. 1000 for cq-lambda-gridworld)")
    rep.add_argument("--out", default="runs", help="root directory for the outputs (default "
                     "runs): they go to OUT/reproduce/NAME/<time>/")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")

    rep.add_argument("--preset", default=None, help="a reproduction's preset, e.g. quick or "
                     "full for collective-transport")

    hm = sub.add_parser("heatmap", help="the scalability or resilience study of the transport "
                        "learners (paper 001, Fig. 6-7) from a study file")
    hm.add_argument("kind", choices=["scalability", "resilience"])
    hm.add_argument("config", help="study file, e.g. configs/studies/collective_transport_quick"
                    ".yaml")
    hm.add_argument("overrides", nargs="*", default=[],
                    help="study keys, e.g. scenarios=100 seeds=2")
    hm.add_argument("--out", default=None, help="output directory (default runs/EXPERIMENT); "
                    "models trained there before are reused")
    hm.add_argument("--quiet", action="store_true", help="no progress bars")

    bench = sub.add_parser("bench", help="throughput benchmarks")
    bench.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    bench.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    bench.add_argument("--only", metavar="TEXT", help="only the entries whose name has TEXT")
    bench.add_argument("--scaling", metavar="PNG", help="the scaling curves (against B, team "
                       "size, and the deep learners' runs) instead, plotted to PNG")

    ren = sub.add_parser("render", help="draw an env's scripted policy: trajectory and GIF")
    ren.add_argument("env", help="env id (e.g. transport)")
    ren.add_argument("overrides", nargs="*", default=[],
                     help="env options, e.g. num_agents=8 gate=true")
    ren.add_argument("--out", required=True, help="directory for the figures")
    ren.add_argument("--seed", type=_seed, default=0, help="seed of the episodes (default 0)")
    ren.add_argument("--steps", type=_positive_int, default=4500,
                     help="at most this many steps per episode (default 4500)")
    ren.add_argument("--episodes", type=_positive_int, default=1,
                     help="episodes drawn, a figure each; the GIF is of the first (default 1)")
    return parser


def _cmd_list(args) -> int:
    from jaxmarl_lab.core.config import configs_root
    from jaxmarl_lab.core.registry import env_spec, learner_spec, list_envs, list_learners
    from jaxmarl_lab.experiments.reproductions import reproductions

    print("envs:")
    for name in list_envs():
        print(f"  {name:24s} {env_spec(name).description}")
    print("learners:")
    for name in list_learners():
        print(f"  {name:24s} {learner_spec(name).description}")
    print("reproductions:")
    for name, rep in reproductions().items():
        print(f"  {name:24s} {rep.description}")
    root = configs_root()  # the checkout's configs/, from wherever the command runs
    if root is None:
        return 0
    shown = root.relative_to(Path.cwd()) if root.is_relative_to(Path.cwd()) else root
    print("configs:")
    for path in sorted(root.glob("*.yaml")):
        print(f"  {shown / path.name}")
    for folder, title in (("brax", "brax configs (jaxmarl-lab train-brax):"),
                          ("sweeps", "sweeps (jaxmarl-lab sweep):"),
                          ("studies", "studies (jaxmarl-lab heatmap):")):
        found = [shown / folder / p.name for p in sorted((root / folder).glob("*.yaml"))]
        if found:
            print(title)
            for path in found:
                print(f"  {path}")
    return 0


def _cmd_train(args) -> int:
    from jaxmarl_lab.core.config import load_config
    from jaxmarl_lab.core.devices import initialize_distributed
    from jaxmarl_lab.core.checkpoint import has_finished
    from jaxmarl_lab.core.runner import load_run_config, new_run_dir, remove_partial, train

    if args.resume:
        if args.config and "=" not in args.config:
            raise ConfigError(f"train takes a CONFIG file or --resume RUN_DIR, not both "
                              f"({args.config!r} and --resume {args.resume!r}): a resume "
                              "reads the run's own config.yaml")
        overrides = ([args.config] if args.config else []) + args.overrides
        cfg = load_run_config(args.resume, overrides)
        initialize_distributed(cfg.run)
        try:
            result = train(cfg, Path(args.resume), resume=True, quiet=args.quiet)
        except KeyboardInterrupt:
            return _interrupted(args.resume)
    else:
        if not args.config:
            raise ConfigError("train needs a CONFIG file or --resume RUN_DIR")
        cfg = load_config(args.config, args.overrides)
        initialize_distributed(cfg.run)
        run_dir = new_run_dir(cfg)
        try:
            result = train(cfg, run_dir, quiet=args.quiet)
        except BaseException as exc:
            # a directory without a checkpoint can be neither resumed nor reused: remove it
            if not has_finished(run_dir / "checkpoints"):
                remove_partial(run_dir)
                if isinstance(exc, KeyboardInterrupt):
                    print("interrupted before the first checkpoint: there is nothing to "
                          f"resume, and {run_dir} was removed", file=sys.stderr)
                    return 130
                if isinstance(exc, NonFiniteError):
                    print(f"error: {exc.before_first_checkpoint(run_dir)}", file=sys.stderr)
                    return 3
                if isinstance(exc, OSError):
                    print(f"error: {_os_error(exc)}; it stopped the run before its first "
                          f"checkpoint, so there is nothing to resume, and {run_dir} was "
                          "removed", file=sys.stderr)
                    return 4
            elif isinstance(exc, KeyboardInterrupt):
                return _interrupted(run_dir)
            raise
    print(json.dumps({k: v for k, v in result.summary.items() if not isinstance(v, list | dict)}))
    print(f"run directory: {result.run_dir}")
    return 0


def _os_error(exc: OSError) -> str:
    return f"{exc.strerror or exc}" + (f" ({exc.filename})" if exc.filename else "")


def _interrupted(run_dir) -> int:
    print(f"interrupted: resume with jaxmarl-lab train --resume {run_dir}", file=sys.stderr)
    return 130


def _cmd_train_brax(args) -> int:
    from jaxmarl_lab.core.runner import new_run_dir, remove_partial
    from jaxmarl_lab.learners.deep import brax_adapter

    cfg = brax_adapter.load_config(args.config, args.overrides)
    run_dir = new_run_dir(cfg, resumable=False)
    try:
        result = brax_adapter.train(cfg, run_dir, quiet=args.quiet)
    except KeyboardInterrupt:
        remove_partial(run_dir)
        print("interrupted: a brax run cannot be resumed, its directory was removed",
              file=sys.stderr)
        return 130
    except BaseException:  # a brax run cannot be resumed: no half-written directory
        remove_partial(run_dir)
        raise
    print(json.dumps(result.summary))
    print(f"run directory: {run_dir}")
    return 0


def _cmd_sweep(args) -> int:
    from jaxmarl_lab.experiments.sweep import run_sweep

    if args.resume and (args.sweep or args.out):
        raise ConfigError("sweep --resume SWEEP_DIR takes no SWEEP file and no --out: the "
                          "directory holds its sweep")
    if not args.resume and not args.sweep:
        raise ConfigError("sweep needs a SWEEP file or --resume SWEEP_DIR")
    summary = run_sweep(args.sweep, out=args.out, resume=args.resume, quiet=args.quiet,
                        distributed=True)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list)}))
    print(f"sweep directory: {summary['sweep_dir']}")
    return 0


def _cmd_evaluate(args) -> int:
    from jaxmarl_lab.experiments.evaluate import evaluate

    result = evaluate(args.run_dir, episodes=args.episodes, max_steps=args.max_steps,
                      seed=args.seed, overrides=args.overrides)
    print(json.dumps(result, indent=2))
    return 0


def _cmd_reproduce(args) -> int:
    from jaxmarl_lab.core.config import RunConfig, check_out_dir
    from jaxmarl_lab.core.devices import distributed_by_environment, initialize_distributed
    from jaxmarl_lab.experiments.reproductions import get

    rep = get(args.name)
    if distributed_by_environment():
        if not rep.distributed:
            raise _one_process_only(f"reproduce {rep.name}")
        initialize_distributed(RunConfig())
    options = {} if args.preset is None else {"preset": rep.check_preset(args.preset)}
    # where the outputs go, not only --out: a file on the way is found before training
    check_out_dir("--out", Path(args.out) / "reproduce" / rep.name)
    out = rep.run(runs=rep.check_runs(args.runs), out_root=Path(args.out), quiet=args.quiet,
                  **options)
    _print_outputs(out)
    return 0


def _cmd_heatmap(args) -> int:
    from jaxmarl_lab.core.config import RunConfig, check_out_dir
    from jaxmarl_lab.core.devices import initialize_distributed
    from jaxmarl_lab.experiments.transport_studies import heatmap

    out = None if args.out is None else check_out_dir("--out", args.out)
    initialize_distributed(RunConfig())  # $JAXMARL_DISTRIBUTED: the models split
    out = heatmap(args.kind, args.config, out, args.overrides, quiet=args.quiet)
    _print_outputs(out)
    return 0


def _print_outputs(out) -> None:
    """``outputs: DIR`` from the process that wrote them (process 0 of several, the others
    hold only their models' shares there)."""
    import jax

    if jax.process_index() == 0:
        print(f"outputs: {out}")


def _cmd_bench(args) -> int:
    from jaxmarl_lab.experiments.bench import run_bench

    run_bench(quick=args.quick, json_path=args.json, only=args.only,
              scaling=args.scaling)
    return 0


def _cmd_render(args) -> int:
    from jaxmarl_lab.core.config import check_out_dir, parse_overrides
    from jaxmarl_lab.experiments.render import render

    overrides = {}
    for path, value in parse_overrides(args.overrides):
        if len(path) != 1:
            raise ConfigError(f"render takes env options as key=value, got {'.'.join(path)!r}")
        overrides[path[0]] = value
    out = check_out_dir("--out", args.out)
    for path in render(args.env, overrides, out, args.seed, args.steps, args.episodes):
        print(path)
    return 0


COMMANDS = {"list": _cmd_list, "train": _cmd_train, "train-brax": _cmd_train_brax,
            "sweep": _cmd_sweep, "evaluate": _cmd_evaluate, "heatmap": _cmd_heatmap,
            "reproduce": _cmd_reproduce, "bench": _cmd_bench, "render": _cmd_render}


#: the commands $JAXMARL_DISTRIBUTED may be set for: train, sweep, heatmap and reproduce
#: collective-transport share their runs over the processes; any other would be the whole
#: job in each of them
DISTRIBUTED_OK = ("list", "train", "sweep", "heatmap", "reproduce")
#: those of them whose processes wait for each other's results (a gather): one that fails
#: must leave at once (:func:`entry`)
GATHERING = ("sweep", "heatmap", "reproduce")


def _one_process_only(command: str) -> ConfigError:
    return ConfigError(
        f"JAXMARL_DISTRIBUTED={os.environ['JAXMARL_DISTRIBUTED']} is set, but jaxmarl-lab "
        f"{command} runs in one process: started in several, each would do the whole job. "
        "Only train, sweep, heatmap and reproduce collective-transport share their runs over "
        f"processes (docs/devices.md); unset it for {command}")


_GOES_ON = (": the same command goes on from the models trained so far (their checkpoints "
            "are kept)")
#: what an interrupt says, by command, where it does not say itself (errors.Interrupted, as a
#: sweep does once its directory exists; train says where to resume once its run exists)
INTERRUPTED = {"sweep": " before the sweep started training",
               "train": " before the run started: nothing was written",
               "heatmap": _GOES_ON, "reproduce collective-transport": _GOES_ON}


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code. A SIGTERM (a scheduler's time limit) stops it as a
    Ctrl-C does, with the same cleanup and resume hint; training with checkpoints first
    keeps the chunk in flight (``core.runner``)."""
    before = signal.getsignal(signal.SIGTERM)
    own = threading.current_thread() is threading.main_thread() and before == signal.SIG_DFL
    if own:
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _main(argv)
    finally:
        if own:
            signal.signal(signal.SIGTERM, before)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _main(argv: list[str] | None) -> int:
    from jaxmarl_lab.core.devices import configure_host_devices, distributed_by_environment
    from jaxmarl_lab.viz import figure_formats

    configure_host_devices()
    command = ""
    try:
        figure_formats()  # a bad $JAXMARL_FIGURE_FORMATS, before any work
        args, extra = build_parser().parse_known_args(argv)
        command = f"{args.command} {getattr(args, 'name', '')}".strip()  # for an interrupt
        # overrides may come after options ("train C --quiet a.b=1"): argparse leaves them over
        if args.command in ("train", "train-brax", "render", "evaluate", "heatmap"):
            # (a new list: the parser's default=[] is one object, which += would grow)
            args.overrides = args.overrides + [x for x in extra
                                               if "=" in x and not x.startswith("-")]
            extra = [x for x in extra if not ("=" in x and not x.startswith("-"))]
        if extra:
            raise ConfigError(f"unrecognized arguments: {' '.join(extra)} (the options "
                              f"are listed by jaxmarl-lab {args.command} --help)")
        if args.command not in DISTRIBUTED_OK and distributed_by_environment():
            raise _one_process_only(args.command)
        return COMMANDS[args.command](args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except NonFiniteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 4
    except OSError as exc:  # a full disk or a lost mount outside a checkpoint save
        resume = ("; a run stopped by this resumes from its last checkpoint with jaxmarl-lab "
                  "train --resume RUN_DIR" if command == "train" else "")
        print(f"error: {_os_error(exc)}{resume}", file=sys.stderr)
        return 4
    except KeyboardInterrupt as exc:
        said = exc.hint if isinstance(exc, Interrupted) else \
            INTERRUPTED.get(command, INTERRUPTED.get(command.split(" ")[0], ""))
        print(f"interrupted{said}", file=sys.stderr)
        return 130


def _a_gathering_job_of_several_processes() -> bool:
    if "jax" not in sys.modules or sys.argv[1:2] not in [[c] for c in GATHERING]:
        return False
    import jax

    return jax.process_count() > 1


def entry() -> None:
    """The ``jaxmarl-lab`` command: :func:`main`, and after an interrupt an exit that skips
    the interpreter's teardown. Orbax's, tensorstore's and XLA's threads cut mid-work (a
    checkpoint save, a compile) printed tracebacks there, or crashed it (exit 139 instead
    of 130).

    A failing process of a sweep, heatmap or reproduction of several (:data:`GATHERING`)
    skips the teardown too: there jax's shutdown waits for the other processes, which wait
    for this one's results, so all of them would wait for jax's shutdown timeout (5
    minutes). Gone, it fails the
    others' next gather, or jax's coordination service misses it and ends them
    (docs/sweeps.md)."""
    try:
        code = main()
    except BaseException:
        if not _a_gathering_job_of_several_processes():
            raise
        traceback.print_exc()
        code = 1
    if code == 130 or (code != 0 and _a_gathering_job_of_several_processes()):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
