import re
from pathlib import Path

import pytest
import yaml

from jaxmarl_lab.core.config import (apply_overrides, dump_yaml, load_config, load_yaml,
                                     parse_overrides, read_yaml, validate_model)
from jaxmarl_lab.core.errors import ConfigError
from conftest import ROOT

GRID = f"{ROOT}/configs/gridworld_cq_lambda.yaml"


def test_overrides_are_yaml_typed():
    parsed = parse_overrides(["learner.gamma=0.9", "run.name=abc", "env.num_agents=3",
                              "learner.collaborators=[[1, 2], [], []]", "run.max_chunks=null"])
    data = apply_overrides({"learner": {"gamma": 0.99}}, parsed)
    assert data["learner"]["gamma"] == 0.9 and data["env"]["num_agents"] == 3
    assert data["learner"]["collaborators"] == [[1, 2], [], []]
    assert data["run"] == {"name": "abc", "max_chunks": None}


def test_exponent_floats_are_floats_and_strings_like_them_stay_strings(tmp_path):
    """YAML 1.1 (PyYAML) reads ``1e-4`` and ``1.0e4`` as strings; they are floats here, in
    files and overrides alike, and a string that looks like one is quoted when written."""
    assert load_yaml("[1e-4, 3E-4, -2e+3, 1.0e4, .5e3, 1.5e-3, 0.1, 7, 1e, e3, 12e]") == \
        [1e-4, 3e-4, -2e3, 1e4, 500.0, 1.5e-3, 0.1, 7, "1e", "e3", "12e"]
    assert parse_overrides(["learner.temperature_min=2e-2"]) == \
        [(["learner", "temperature_min"], 0.02)]
    data = {"name": "1e3", "lr": 1e-4, "tag": "1.0e4", "word": "abc"}
    assert "'1e3'" in dump_yaml(data) and load_yaml(dump_yaml(data)) == data
    path = tmp_path / "c.yaml"
    path.write_text(Path(ROOT, "configs", "gridworld_cq_lambda.yaml").read_text()
                    + "\n# a learning rate as papers write it\n")
    with pytest.raises(ConfigError, match=r"run.name = 1000.0 is not allowed: input should "
                                          r"be a valid string; YAML read a number here, so "
                                          r"quote the text, as in run.name=\"'...'\""):
        load_config(path, ["run.name=1e3"])
    cfg = load_config(path, ["learner.alpha0=5e-1", "run.name='1e3'"])  # quoted, as 100
    assert cfg.learner_options.alpha0 == 0.5 and cfg.run.name == "1e3"
    assert load_yaml(dump_yaml(cfg.data)) == cfg.data
    assert load_yaml("[._e3, 1_0e3]") == ["._e3", "1_0e3"]  # YAML 1.2 has no _ in floats
    # files this package wrote are read by PyYAML's rules: the older ones (yaml.safe_dump)
    # left strings like 1e3 plain, and what dump_yaml writes reads the same either way
    (tmp_path / "old.yaml").write_text(yaml.safe_dump(cfg.data | {"experiment": "2e5"}))
    (tmp_path / "new.yaml").write_text(dump_yaml(cfg.data | {"experiment": "2e5"}))
    for name in ("old.yaml", "new.yaml"):
        assert read_yaml(tmp_path / name, written=True) == cfg.data | {"experiment": "2e5"}


def test_resolved_config_fills_defaults():
    cfg = load_config(f"{ROOT}/configs/gridworld_cq_lambda.yaml", ["run.num_runs=2"])
    assert cfg.data["learner"]["lambda"] == 0.5 and cfg.data["learner"]["alpha0"] == 0.95
    assert cfg.data["run"]["num_runs"] == 2 and cfg.data["env"]["num_agents"] == 2
    assert cfg.learner_options.lam == 0.5


@pytest.mark.parametrize("name", sorted(p.name for p in Path(ROOT, "configs").glob("*.yaml")))
def test_every_shipped_config_validates(name):
    cfg = load_config(f"{ROOT}/configs/{name}")
    assert cfg.experiment and cfg.data["env"]["id"] and cfg.data["learner"]["id"]


def test_seeds_are_32_bit():
    """PRNGKey keeps a seed's low 32 bits (2**32 trained what seed 0 trains) and 2**63 was
    an OverflowError traceback; 2**32 - 1 is the largest seed, though it is beyond int32."""
    from jaxmarl_lab.experiments.transport_studies import StudyConfig

    assert load_config(GRID, [f"run.seed={2**32 - 1}"]).run.seed == 2**32 - 1
    for seed in (2**32, 2**63, 10**30):
        with pytest.raises(ConfigError, match=rf"^run.seed = {seed} is not allowed: it must be "
                                              r"at most 2\*\*32 - 1 = 4294967295 \(jax's PRNGKey"):
            load_config(GRID, [f"run.seed={seed}"])
    with pytest.raises(ConfigError, match=r"run.seed = -1 is not allowed: .*greater than or "
                                          r"equal to 0"):
        load_config(GRID, ["run.seed=-1"])
    with pytest.raises(ConfigError, match=r"^study.test_seed = 4294967296 is not allowed"):
        validate_model(StudyConfig, {"learners": {"a": "a.yaml"}, "test_seed": 2**32}, "study")


@pytest.mark.parametrize("override", ["env.max_steps=3000000000", "learner.n_episodes=3000000000",
                                      "learner.steps_per_chunk=99999999999",
                                      "learner.collaborators=[[1], [3000000000]]"])
def test_ints_are_within_int32(override):
    """An int beyond int32 was an OverflowError traceback once it became an array."""
    key, value = override.split("=")
    with pytest.raises(ConfigError, match=rf"^{key} = {re.escape(value)} is not allowed: it "
                                          r"must be within int32's range, \|x\| <= 2147483647"):
        load_config(GRID, [override])
    assert load_config(GRID, ["env.max_steps=2147483647"]).env_options.max_steps == 2**31 - 1


@pytest.mark.parametrize("name", ["../mine", "a/b", "/abs/path", "..", ".", "a\\b"])
def test_experiment_names_one_directory_under_out_dir(name):
    """out_dir/experiment/name: an experiment with '/' or '..' put the run outside out_dir."""
    with pytest.raises(ConfigError, match=rf"^experiment = {re.escape(repr(name))} is not "
                                          r"allowed: it names one directory under out_dir: "
                                          r"no '/' and not '.' or '..'$"):
        load_config(GRID, [f"experiment='{name}'"])
    assert load_config(GRID, ["experiment=mine.v2"]).experiment == "mine.v2"


def test_experiment_of_brax_and_study_files_names_one_directory():
    from jaxmarl_lab.experiments.transport_studies import StudyConfig
    from jaxmarl_lab.learners.deep.brax_adapter import BraxExperiment

    with pytest.raises(ConfigError, match=r"^study.experiment = '../x' is not allowed: it "
                                          "names one directory under runs"):
        validate_model(StudyConfig, {"learners": {"a": "a.yaml"}, "experiment": "../x"}, "study")
    with pytest.raises(ConfigError, match=r"^experiment = '/x' is not allowed: it names one "
                                          "directory under out_dir"):
        validate_model(BraxExperiment, {"experiment": "/x", "algorithm": "ppo", "env": {},
                                        "train": {}})


@pytest.mark.parametrize("override, said", [
    ("run.num_runs=true", "run.num_runs = True is not allowed: it must be a number, not a "
                          "boolean"),
    ("learner.gamma=true", "learner.gamma = True is not allowed: it must be a number, not a "
                           "boolean"),
    ("learner.gamma=no", "learner.gamma = False is not allowed: it must be a number"),
    ("run.max_chunks=true", "run.max_chunks = True is not allowed: it must be a number"),
    ("learner.alpha0='0.1'", "learner.alpha0 = '0.1' is not allowed: it must be a number, not "
                             "a string (write the number without quotes)"),
    ("env.num_agents='2'", "env.num_agents = '2' is not allowed: it must be a number, not a "
                           "string"),
    ("learner.collaborators=[[true], []]", "learner.collaborators = [[True], []] is not "
                                           "allowed: True in it is a boolean"),
    ("learner.collaborators=[['1'], []]", "learner.collaborators = [['1'], []] is not "
                                          "allowed: '1' in it is a string"),
])
def test_booleans_and_strings_are_not_numbers(override, said):
    """pydantic's lax mode read true as 1 (run.num_runs=true trained one run) and '0.1' as
    0.1; a number is refused unless it was written as one."""
    with pytest.raises(ConfigError, match="^" + re.escape(said)):
        load_config(GRID, [override])


def test_booleans_and_strings_where_they_belong_still_pass(tmp_path):
    cfg = load_config(GRID, ["learner.gamma=1", "run.tensorboard=true", "run.name='12'",
                             "learner.exploration=epsilon_greedy", "run.max_chunks=null",
                             "learner.collaborators=[[1], [0]]", "run.progress=no"])
    assert cfg.learner_options.gamma == 1.0 and isinstance(cfg.learner_options.gamma, float)
    assert cfg.run.tensorboard is True and cfg.run.name == "12" and cfg.run.progress is False
    assert cfg.learner_options.collaborators == [[1], [0]]
    game = f"{ROOT}/configs/climbing_game_ivq.yaml"
    payoff = "[[11, -30, 0], [-30, 7, 6], [0, 0, 5]]"
    assert load_config(game, ["env.game=custom", f"env.payoff={payoff}"]).env_options.payoff[0] \
        == [11.0, -30.0, 0.0]
    with pytest.raises(ConfigError, match=r"^env.payoff = .* is not allowed: True in it is a "
                                          "boolean"):
        load_config(game, ["env.game=custom", f"env.payoff={payoff.replace('11', 'true')}"])
    path = tmp_path / "quoted.yaml"
    path.write_text(re.sub(r"\n  alpha0: [^\n#]*", '\n  alpha0: "0.1"', Path(GRID).read_text()))
    with pytest.raises(ConfigError, match=r"^learner.alpha0 = '0.1' is not allowed"):
        load_config(path)


def test_a_key_twice_in_a_file_or_override_is_refused(tmp_path):
    """YAML keeps a repeated key's last value: a second ``learner:`` replaced the first."""
    text = Path(GRID).read_text()
    top = text.index("learner:")
    line = text[:top].count("\n") + 1
    path = tmp_path / "twice.yaml"
    path.write_text(text + "\nlearner:\n  id: q_lambda\n")
    last = path.read_text().count("\n") - 1
    with pytest.raises(ConfigError, match=rf"^config file '{re.escape(str(path))}' has the key "
                                          rf"'learner' twice \(lines {line} and {last}\): a key "
                                          r"is allowed once in a mapping \(YAML keeps only the "
                                          r"last\)$"):
        load_config(path)
    path.write_text(text.replace("learner:\n", "learner:\n  gamma: 0.9\n  gamma: 0.8\n", 1))
    with pytest.raises(ConfigError, match=rf"has the key 'gamma' twice \(lines {line + 1} and "
                                          rf"{line + 2}\)"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"^override 'learner.collaborators=\{a: 1, a: 2\}' "
                                          r"has the key 'a' twice: a key is allowed once"):
        parse_overrides(["learner.collaborators={a: 1, a: 2}"])
    # a merge key's values may be overridden: that is no key twice
    assert load_yaml("a: &x {p: 1, q: 2}\nb:\n  <<: *x\n  p: 3\n") == \
        {"a": {"p": 1, "q": 2}, "b": {"p": 3, "q": 2}}


def test_a_misspelled_section_says_so_with_a_hint(tmp_path):
    """``learnr:`` said only "missing required key 'learner'"."""
    path = tmp_path / "typo.yaml"
    path.write_text(Path(GRID).read_text().replace("learner:", "learnr:", 1))
    with pytest.raises(ConfigError, match=r"^unknown key 'learnr'; did you mean 'learner'\?$"):
        load_config(path)
