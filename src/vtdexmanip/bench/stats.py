"""Statistics of a benchmark comparison with `rliable` (Agarwal et al., 2021): the interquartile mean (IQM)
with stratified-bootstrap 95 % intervals, the probability of improvement P(X > Y) and performance profiles.

Scores are success rates in [0, 1], one per seed (run) and task. A score matrix has shape (runs, tasks);
"stratified" bootstrap resamples runs within each task. Per task the matrix has one column. Where methods
have different numbers of seeds on a task, the matrices use the first ``min`` seeds of each (sorted by seed),
so that every task weighs the same; the tables say how many.
"""

from __future__ import annotations

import numpy as np

REPS = 2000
"""Bootstrap replicates (rliable's default is 50,000; 2,000 keeps a report to seconds and moves the interval
ends by well under a point)."""
SEED = 0


def _rly():
    import warnings

    warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
    from rliable import library as rly
    from rliable import metrics

    return rly, metrics


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all entries of `scores` (runs x tasks): the mean of the middle 50 %."""
    _, metrics = _rly()
    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=float)))


def iqm_ci(scores: np.ndarray, reps: int = REPS, seed: int = SEED) -> tuple[float, float, float]:
    """(IQM, low, high): the IQM of `scores` (runs x tasks) and its stratified-bootstrap 95 % interval."""
    rly, metrics = _rly()
    scores = np.asarray(scores, dtype=float)
    point, interval = rly.get_interval_estimates(
        {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
        random_state=np.random.RandomState(seed))
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def probability_of_improvement(x: np.ndarray, y: np.ndarray, reps: int = REPS,
                               seed: int = SEED) -> tuple[float, float, float]:
    """(P(X > Y), low, high): the probability that a run of X scores above a run of Y on a random task (ties
    count half; the Mann-Whitney U statistic averaged over tasks), with its stratified-bootstrap 95 %
    interval. `x`, `y`: (runs, tasks) with the same tasks."""
    rly, metrics = _rly()
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    point, interval = rly.get_interval_estimates(
        {"x,y": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=reps,
        random_state=np.random.RandomState(seed))
    return float(point["x,y"][0]), float(interval["x,y"][0, 0]), float(interval["x,y"][1, 0])


def performance_profiles(score_dict: dict[str, np.ndarray], path: str, reps: int = REPS) -> str:
    """A PNG of each method's performance profile: the fraction of runs (over tasks) whose success rate is
    above tau, for tau in [0, 1], with a 95 % stratified-bootstrap band. Returns `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rly, _ = _rly()
    taus = np.linspace(0.0, 1.0, 41)
    np.random.seed(SEED)  # rliable's profile bootstrap draws from numpy's global generator
    dists, cis = rly.create_performance_profile({k: np.asarray(v, float) for k, v in score_dict.items()}, taus,
                                                reps=reps)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name in score_dict:
        ax.plot(taus, dists[name], label=name)
        ax.fill_between(taus, cis[name][0], cis[name][1], alpha=0.2)
    ax.set_xlabel("success rate tau")
    ax.set_ylabel("fraction of runs with success > tau")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from ..atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def score_matrix(per_task: dict[str, list[float]], tasks: list[str], runs: int) -> np.ndarray:
    """(runs, tasks) from {task: per-seed scores}, the first `runs` seeds of each task."""
    return np.array([[per_task[t][i] for t in tasks] for i in range(runs)], dtype=float)
