"""Errors users see. Each carries one sentence: the key, the value and what is allowed."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class ConfigError(ValueError):
    """Bad user input (config, CLI argument, file). The CLI prints it as one line and exits 2."""


class NonFiniteError(RuntimeError):
    """A training metric or parameter became NaN or inf."""

    def __init__(self, run: int, step: int, name: str, chunk: int, kept: bool = True):
        self.run, self.step, self.name, self.chunk = run, step, name, chunk
        super().__init__(f"{self._what()}; training stopped and the last good checkpoint was "
                         "kept" if kept else f"{self._what()}; training stopped before any "
                         "checkpoint was written")

    def _what(self) -> str:
        return (f"non-finite value in '{self.name}' of run {self.run} at env step {self.step} "
                f"(chunk {self.chunk})")

    def before_first_checkpoint(self, run_dir) -> str:
        """The message when no checkpoint was written yet and ``run_dir`` was removed."""
        return (f"{self._what()}; training stopped before its first checkpoint, so there is "
                f"nothing to resume and {run_dir} was removed")


class Interrupted(KeyboardInterrupt):
    """A Ctrl-C that knows what it left: ``hint`` (": resume with ...") ends the CLI's
    "interrupted" line."""

    def __init__(self, hint: str):
        super().__init__(hint)
        self.hint = hint


class CheckpointError(RuntimeError):
    """A checkpoint could not be written (a full disk, a lost mount). The CLI exits 4."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """"did you mean 'x' or 'y'?" for the closest choices, or all of them when none is close."""
    choices = sorted(choices)
    close = difflib.get_close_matches(name, choices, n=3, cutoff=0.5)
    if close:
        return "did you mean " + " or ".join(repr(c) for c in close) + "?"
    return "allowed: " + ", ".join(repr(c) for c in choices)
