"""Convergence measures of paper 002 (Kartoun et al. 2005), Sec. 3, as read here.

The paper defines (i) "convergence to near optimality - mean of the last N_t learning step
values" and (ii) "convergence to optimality - number of learning steps required to achieve
the shortest path and repeat it infinite number of times". A "learning step value" is the
number of steps of one learning episode (Fig. 5-6 plot it per episode), so:

* near optimality = the mean length, in steps, of the last ``N_t`` training episodes;
* optimality = the first episode e (1-based) after which the greedy path from the start is
  a shortest path and stays one after every later episode. A run whose greedy path is not
  optimal after its last episode never converged and scores ``n_episodes + 1``.

"Repeat it infinite number of times" cannot be observed in finite training, and the
exploring policy never repeats a path for ever, hence the greedy path and the censoring.
"""

from __future__ import annotations

import numpy as np


def episodes_to_optimality(greedy_optimal: np.ndarray) -> np.ndarray:
    """``[..., E] bool -> [...]``: first episode from which every later greedy path is optimal."""
    greedy_optimal = np.asarray(greedy_optimal, bool)
    n = greedy_optimal.shape[-1]
    # suffix_all[k] = all(greedy_optimal[k:]); the answer is the first k with suffix_all.
    suffix_all = np.flip(np.logical_and.accumulate(np.flip(greedy_optimal, -1), -1), -1)
    first = np.where(suffix_all.any(-1), suffix_all.argmax(-1), n)
    return first + 1


def near_optimality(lengths: np.ndarray, window: int) -> np.ndarray:
    """``[..., E] -> [...]``: mean length of the last ``window`` completed episodes.

    Episodes not yet completed are marked -1 and skipped; with none completed, NaN."""
    lengths = np.asarray(lengths, float)
    done = lengths >= 0
    # rank of each completed episode counted from the last completed one
    from_end = np.flip(np.cumsum(np.flip(done, -1), -1), -1)
    take = done & (from_end <= window)
    count = take.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (lengths * take).sum(-1) / count, np.nan)
