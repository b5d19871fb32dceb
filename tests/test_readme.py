"""README's commands stay true: CI runs exactly its test command."""

import re
from pathlib import Path

from conftest import ROOT


def test_ci_runs_the_readme_test_command():
    readme = Path(ROOT, "README.md").read_text()
    block = re.search(r"<!-- test-command -->\n(.*?)\n<!-- /test-command -->", readme, re.S)
    command = block.group(1).strip()
    ci_lines = Path(ROOT, ".ci", "run").read_text().strip().splitlines()
    assert ci_lines[-1].strip() == command


def test_readme_main_job_names_a_config_that_exists():
    readme = Path(ROOT, "README.md").read_text()
    configs = re.findall(r"jaxmarl-lab train (configs/\S+\.yaml)", readme)
    assert configs and all(Path(ROOT, c).is_file() for c in configs)
