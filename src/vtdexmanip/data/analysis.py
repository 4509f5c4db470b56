"""Dataset statistics and the tactile t-SNE view (paper Fig. 1(b)-(e), appendix A.3).

Both functions read a folder in the released layout (see :mod:`.layout`),
skip trajectories that :func:`~.layout.scan_dataset` finds broken, write PNG
figures with matplotlib's Agg backend and return the numbers they plotted.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Callable

import numpy as np

from .layout import N_SENSORS, Trajectory, scan_dataset
from .preprocess import binarize, effective_threshold, on_frames

__all__ = ["dataset_stats", "contact_frequency", "tsne_figure"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _class_order(trajs: list[Trajectory]) -> list[str]:
    seen: dict[str, int] = {}
    for t in trajs:
        seen.setdefault(t.cls, t.class_id)
    return sorted(seen, key=lambda c: (seen[c], c))


def dataset_stats(
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    threshold: float = 0.2,
    force_threshold: float | None = None,
    object_of: Callable[[Trajectory], str | None] | None = None,
    bins: int = 30,
) -> dict:
    """Per-task counts and three figures in ``out_dir``.

    Figures: ``trajectories_objects_per_task.png``, ``frames_on_off_per_task.png``
    (a frame is "on" when any channel is ``>= threshold`` volts, or the voltage of
    ``force_threshold`` newtons) and ``frames_per_trajectory_hist.png``.

    Objects are counted with ``object_of(trajectory)`` (default: the record's
    ``object``/``object_id``/``obj`` field).  The released info files keep only
    ``id``, ``class`` and ``class_id``, so without such a field the object
    counts are ``None`` and only trajectories are plotted.

    Returns ``{"classes", "trajectories_per_class", "objects_per_class",
    "frames_per_class", "frames_on_per_class", "frames_off_per_class",
    "frames_per_trajectory" (vid -> n), "threshold", "n_skipped_problems",
    "figures" (name -> path)}``.
    """
    plt = _plt()
    ds = scan_dataset(root, strict=False)
    trajs = list(ds)
    thr = effective_threshold(threshold, force_threshold)
    get_obj = object_of or (lambda t: t.object_name)
    classes = _class_order(trajs)

    n_traj: dict[str, int] = defaultdict(int)
    objects: dict[str, set] = defaultdict(set)
    any_object = False
    n_on: dict[str, int] = defaultdict(int)
    n_all: dict[str, int] = defaultdict(int)
    per_traj: dict[str, int] = {}
    for t in trajs:
        n_traj[t.cls] += 1
        o = get_obj(t)
        if o is not None:
            objects[t.cls].add(str(o))
            any_object = True
        n_on[t.cls] += int(on_frames(t.tactile_flat, thr).sum())
        n_all[t.cls] += t.n_frames
        per_traj[t.vid] = t.n_frames

    result = {
        "classes": classes,
        "threshold": thr,
        "trajectories_per_class": {c: n_traj[c] for c in classes},
        "objects_per_class": {c: len(objects[c]) for c in classes} if any_object else None,
        "frames_per_class": {c: n_all[c] for c in classes},
        "frames_on_per_class": {c: n_on[c] for c in classes},
        "frames_off_per_class": {c: n_all[c] - n_on[c] for c in classes},
        "frames_per_trajectory": per_traj,
        "n_skipped_problems": sum(p.severity == "error" for p in ds.problems),
        "figures": {},
    }

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    x = np.arange(len(classes))
    width_fig = max(6.0, 0.8 * len(classes) + 2)

    # (b) trajectories and objects per task
    fig, ax = plt.subplots(figsize=(width_fig, 4))
    w = 0.4 if any_object else 0.6
    ax.bar(x - (w / 2 if any_object else 0), [n_traj[c] for c in classes], w, label="trajectories")
    if any_object:
        ax.bar(x + w / 2, [len(objects[c]) for c in classes], w, label="objects")
    ax.set_xticks(x, classes, rotation=30, ha="right")
    ax.set_ylabel("count")
    ax.set_title("Trajectories and objects per task" if any_object else "Trajectories per task (objects unknown)")
    ax.legend()
    fig.tight_layout()
    p = out / "trajectories_objects_per_task.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    result["figures"]["trajectories_objects_per_task"] = str(p)

    # (c) on / off frames per task
    fig, ax = plt.subplots(figsize=(width_fig, 4))
    on = np.array([n_on[c] for c in classes])
    off = np.array([n_all[c] - n_on[c] for c in classes])
    ax.bar(x, on, 0.6, label="on (contact)")
    ax.bar(x, off, 0.6, bottom=on, label="off (no contact)")
    ax.set_xticks(x, classes, rotation=30, ha="right")
    ax.set_ylabel("frames")
    ax.set_title(f"Frames with / without contact per task (threshold {thr:.3g} V)")
    ax.legend()
    fig.tight_layout()
    p = out / "frames_on_off_per_task.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    result["figures"]["frames_on_off_per_task"] = str(p)

    # (d) frames per trajectory
    fig, ax = plt.subplots(figsize=(7, 4))
    data = [[t.n_frames for t in trajs if t.cls == c] for c in classes]
    if trajs:
        ax.hist(data, bins=bins, stacked=True, label=classes)
        ax.legend(fontsize="small")
    ax.set_xlabel("frames per trajectory")
    ax.set_ylabel("trajectories")
    ax.set_title("Trajectory length")
    fig.tight_layout()
    p = out / "frames_per_trajectory_hist.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    result["figures"]["frames_per_trajectory_hist"] = str(p)
    return result


def contact_frequency(voltages, threshold: float = 0.2, length: int = 500) -> np.ndarray | None:
    """Per-sensor contact frequency of one trajectory, as in the paper's appendix A.3.

    Binarise (``> threshold``), keep the frames from the first to the last frame
    with any contact, loop that segment (or cut it) to exactly ``length``
    frames and average each sensor over it.  Returns (20,) float64, or None
    for a trajectory without any contact.
    """
    v = np.asarray(voltages, dtype=np.float64).reshape(-1, N_SENSORS)
    b = binarize(v, threshold)
    contact = np.nonzero(b.any(axis=1))[0]
    if len(contact) == 0:
        return None
    seg = b[contact[0] : contact[-1] + 1]
    reps = -(-length // len(seg))  # ceil
    seg = np.concatenate([seg] * reps, axis=0)[:length]
    return seg.mean(axis=0, dtype=np.float64)


def tsne_figure(
    root: str | os.PathLike,
    out_png: str | os.PathLike,
    seed: int = 0,
    threshold: float = 0.2,
    force_threshold: float | None = None,
    length: int = 500,
    perplexity: float | None = None,
) -> dict:
    """t-SNE of per-trajectory contact frequencies (20-d), coloured by class.

    The perplexity defaults to ``min(30, max(1, (N - 1) / 3))`` so that small
    datasets work; exact t-SNE is used up to 500 trajectories, Barnes-Hut above.  Trajectories without any contact are left out (listed
    under ``"skipped"``).  Needs scikit-learn.

    Returns ``{"vids", "classes", "class_ids", "features" (N, 20),
    "embedding" (N, 2), "perplexity", "threshold", "skipped", "figure"}``.
    """
    try:
        from sklearn.manifold import TSNE
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("tsne_figure needs scikit-learn: pip install scikit-learn") from exc
    plt = _plt()

    ds = scan_dataset(root, strict=False)
    thr = effective_threshold(threshold, force_threshold)
    vids, classes, class_ids, feats, skipped = [], [], [], [], []
    for t in ds:
        f = contact_frequency(t.tactile_flat, thr, length)
        if f is None:
            skipped.append(t.vid)
            continue
        vids.append(t.vid)
        classes.append(t.cls)
        class_ids.append(t.class_id)
        feats.append(f)
    n = len(feats)
    if n < 2:
        raise ValueError(f"t-SNE needs at least 2 trajectories with contact, found {n} in {root}")
    X = np.stack(feats)
    perp = float(perplexity) if perplexity is not None else min(30.0, max(1.0, (n - 1) / 3.0))
    perp = min(perp, n - 1 - 1e-6)
    method = "exact" if n <= 500 else "barnes_hut"  # exact is faster (and steadier) for small N
    emb = TSNE(
        n_components=2, perplexity=perp, init="pca", random_state=seed, learning_rate="auto", method=method
    ).fit_transform(X)

    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    order = sorted(set(zip(class_ids, classes)))
    cmap = plt.get_cmap("tab10" if len(order) <= 10 else "tab20")
    for k, (cid, cname) in enumerate(order):
        m = np.array([c == cid for c in class_ids])
        ax.scatter(emb[m, 0], emb[m, 1], s=14, color=cmap(k % cmap.N), label=cname)
    ax.set_title(f"t-SNE of tactile contact frequency ({n} trajectories)")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize="small", markerscale=1.5)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return {
        "vids": vids,
        "classes": classes,
        "class_ids": class_ids,
        "features": X,
        "embedding": emb,
        "perplexity": perp,
        "threshold": thr,
        "skipped": skipped,
        "figure": str(out),
    }
