"""`vtdex report RUNS_DIR --out DIR`: the paper's Tables 2-7 and Figure 3 from run folders.

Every folder below RUNS_DIR with a ``config.json`` is a run. Its results are read from ``bench.json``
(written by `vtdex bench`: every evaluation condition, the package version, the config hash), else from
the ``eval.json`` of a plain `vtdex eval` (version "unknown"). Runs are grouped into cells by task,
method, grid variant, evaluation condition and the run properties the paper's tables vary (camera,
tactile threshold / noise / hysteresis / mask); a cell averages seeds only when their package version
and config hash agree. Runs that differ in either are never mixed: they become separate cells, labelled
with what differs, and the report says so. Reading runs and grouping them into cells: `bench/cells.py`.

A cell is the mean ± std over seeds of each seed's success rate (%), the std being the sample standard
deviation (``ddof=1``; none with one seed), with the number of seeds and the episodes per seed and split.
A task mean (Table 2's last rows, Table 3) is the mean over tasks of the cell means, its ± the mean of
the cells' stds — the convention of the paper's Table 2 (Base: 34.8 ± 5.8 from the six tasks' numbers).

Outputs: ``tables.md`` (all tables and notes), ``table2.csv`` ... ``table7.csv``, ``cells.csv`` (every cell),
``figure3.png`` (training success against env steps, mean ± std band over seeds per method, one panel per
task, from each run's ``history.jsonl``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os

import numpy as np

from ..atomic import atomic_path, atomic_write_text
from .cells import PROPERTY_DEFAULTS, SPLITS, Cell, RunRecord, _differences, build_cells, cells_for, find_runs
from .paper_tables import TABLES, TASK_TITLES, paper_cell


# -- formatting ----------------------------------------------------------------------------------------------------
def fmt(mean, std, n=None) -> str:
    if mean is None:
        return "missing"
    if std is None:
        return f"{mean:.1f}" + (" (1 seed)" if n == 1 else "")
    return f"{mean:.1f} ± {std:.1f}"


def fmt_paper(v) -> str:
    return "-" if v is None else f"{v[0]:.1f} ± {v[1]:.1f}"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(x) for x in r) + " |" for r in rows]
    return "\n".join(out)


def _csv(header: list[str], rows: list[list]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _method_order(methods) -> list[str]:
    from ..models.methods import METHODS

    order = list(reversed(list(METHODS)))  # base, t, v, ..., vt_joint_pretrain: the paper's column order
    return sorted(methods, key=lambda m: (order.index(m) if m in order else len(order), m))


def _display(method: str) -> str:
    from ..models.methods import METHODS

    return METHODS[method].display if method in METHODS else method


HEADER = ["row", "seen (ours)", "seen (paper)", "unseen (ours)", "unseen (paper)", "seeds", "episodes/seed",
          "version", "config"]
CSV_HEADER = ["table", "row", "task", "method", "variant", "eval", "seen_mean", "seen_std", "paper_seen_mean",
              "paper_seen_std", "unseen_mean", "unseen_std", "paper_unseen_mean", "paper_unseen_std", "n_seeds",
              "seeds", "episodes_seen", "episodes_unseen", "version", "config_hash"]


def _row(table: str, label: str, cell: Cell | None, paper: dict | None) -> tuple[list[str], list]:
    ps, pu = (paper or {}).get("seen"), (paper or {}).get("unseen")
    if cell is None:
        md = [label, "missing", fmt_paper(ps), "missing", fmt_paper(pu), "0", "-", "-", "-"]
        csv_row = [table, label, "", "", "", "", "", "", *(ps or ("", "")), "", "", *(pu or ("", "")), 0, "", "",
                   "", "", ""]
        return md, csv_row
    sm, ss, n = cell.stat("seen")
    um, us, nu = cell.stat("unseen")
    md = [label, fmt(sm, ss, n), fmt_paper(ps), fmt(um, us, nu), fmt_paper(pu), str(max(n, nu)),
          f"{cell.episodes('seen')} / {cell.episodes('unseen')}", cell.version, cell.config_hash[:8]]
    r = lambda v: "" if v is None else round(v, 3)  # noqa: E731
    csv_row = [table, label, cell.task, cell.method, cell.variant, cell.condition, r(sm), r(ss),
               *(ps or ("", "")), r(um), r(us), *(pu or ("", "")), max(n, nu),
               " ".join(map(str, cell.seeds())), cell.episodes("seen"), cell.episodes("unseen"), cell.version,
               cell.config_hash]
    return md, csv_row


def task_mean(cells_by_task: dict[str, Cell]) -> dict:
    """Mean over tasks of the cell means, ± the mean of the cell stds (the paper's Table 2 convention)."""
    out = {}
    for split in SPLITS:
        stats = [c.stat(split) for c in cells_by_task.values()]
        stats = [s for s in stats if s[0] is not None]
        if not stats:
            out[split] = (None, None, 0)
            continue
        mean = sum(s[0] for s in stats) / len(stats)
        stds = [s[1] for s in stats if s[1] is not None]
        out[split] = (mean, sum(stds) / len(stds) if len(stds) == len(stats) else None, len(stats))
    return out


def build_tables(cells: list[Cell]) -> tuple[dict[str, dict], list[str]]:
    """{table: {"title", "md_rows", "csv_rows", "note"}} and notes."""
    notes = []
    tables = {}
    main = [c for c in cells if c.condition == "default" and all(
        c.props.get(k) == v or (isinstance(v, float) and c.props.get(k) is not None
                                and math.isclose(c.props[k], v)) for k, v in PROPERTY_DEFAULTS.items())]
    # Table 2: every (task, method) of ours in the main setting, and every paper cell
    md_rows, csv_rows = [], []
    tasks = [t for t in TASK_TITLES if any(c.task == t for c in main)] + sorted(
        {c.task for c in main} - set(TASK_TITLES))
    methods = _method_order({c.method for c in main} | {r["match"]["method"] for r in TABLES["table2"]["rows"]})
    per_method: dict[str, dict[str, Cell]] = {}
    for task in list(TASK_TITLES) + [t for t in tasks if t not in TASK_TITLES]:
        for m in methods:
            paper = paper_cell("table2", task, m)
            found = cells_for(main, {"task": task, "method": m})
            if not found and paper is None:
                continue
            for cell in found or [None]:
                label = f"{TASK_TITLES.get(task, task)} / {_display(m)}" + (
                    f" [{cell.label.split('[', 1)[1]}" if cell is not None and "[" in cell.label else "")
                a, b = _row("table2", label, cell, paper)
                md_rows.append(a)
                csv_rows.append(b)
            if len(found) == 1:
                per_method.setdefault(m, {})[task] = found[0]
            elif len(found) > 1:
                notes.append(f"task mean of {m}: {task} left out (several groups of runs, see above)")
    mean_rows = []
    for m in methods:
        got = per_method.get(m, {})
        paper = paper_cell("table2", "mean", m)
        if not got and paper is None:
            continue
        tm = task_mean(got) if got else {s: (None, None, 0) for s in SPLITS}
        label = f"Task Mean / {_display(m)}" + (f" ({len(got)} of 6 tasks)" if got and len(got) != 6 else "")
        ps, pu = (paper or {}).get("seen"), (paper or {}).get("unseen")
        mean_rows.append((m, label, tm, ps, pu))
        md_rows.append([label, fmt(tm["seen"][0], tm["seen"][1]), fmt_paper(ps), fmt(tm["unseen"][0], tm["unseen"][1]),
                        fmt_paper(pu), "-", "-", "-", "-"])
        r = lambda v: "" if v is None else round(v, 3)  # noqa: E731
        csv_rows.append(["table2", label, "mean", m, "", "default", r(tm["seen"][0]), r(tm["seen"][1]),
                         *(ps or ("", "")), r(tm["unseen"][0]), r(tm["unseen"][1]), *(pu or ("", "")),
                         "", "", "", "", "", ""])
    tables["table2"] = {"title": TABLES["table2"]["title"] + " (and every other method we ran)",
                        "md": md_rows, "csv": csv_rows}
    # Table 3: six-task means per method
    md3, csv3 = [], []
    for m in _method_order(set(per_method) | {r["match"]["method"] for r in TABLES["table3"]["rows"]}):
        got = per_method.get(m, {})
        paper = paper_cell("table3", "mean", m)
        tm = task_mean(got) if got else {s: (None, None, 0) for s in SPLITS}
        label = _display(m) + (f" ({len(got)} of 6 tasks: {', '.join(got)})" if got and len(got) != 6 else "")
        ps, pu = (paper or {}).get("seen"), (paper or {}).get("unseen")
        md3.append([label, fmt(tm["seen"][0], tm["seen"][1]), fmt_paper(ps), fmt(tm["unseen"][0], tm["unseen"][1]),
                    fmt_paper(pu), "-", "-", "-", "-"])
        r = lambda v: "" if v is None else round(v, 3)  # noqa: E731
        csv3.append(["table3", label, "mean", m, "", "default", r(tm["seen"][0]), r(tm["seen"][1]), *(ps or ("", "")),
                     r(tm["unseen"][0]), r(tm["unseen"][1]), *(pu or ("", "")), "", "", "", "", "", ""])
    tables["table3"] = {"title": TABLES["table3"]["title"] + " (ours: over the tasks we ran)", "md": md3, "csv": csv3}
    # Tables 4-7: the paper's rows, matched by run properties
    for name in ("table4", "table5", "table6", "table7"):
        md, cs = [], []
        for prow in TABLES[name]["rows"]:
            found = cells_for(cells, prow["match"])
            for cell in found or [None]:
                label = prow["label"] + (f" [{cell.label.split('[', 1)[1]}" if cell and "[" in cell.label else "")
                a, b = _row(name, label, cell, prow)
                md.append(a)
                cs.append(b)
        tables[name] = {"title": TABLES[name]["title"], "md": md, "csv": cs, "note": TABLES[name].get("note")}
    return tables, notes


# -- Figure 3 ----------------------------------------------------------------------------------------------------------
def _history(path: str) -> list[tuple[float, float]]:
    pts = []
    try:
        with open(os.path.join(path, "history.jsonl")) as fh:
            for line in fh:
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                if row.get("success_rate") is not None:
                    pts.append((float(row["env_steps"]), 100.0 * float(row["success_rate"])))
    except OSError:
        pass
    return pts


def figure3(records: list[RunRecord], path: str) -> str | None:
    """Training success (the rolling success of finished episodes logged per iteration) against env steps:
    mean ± std over the seeds of each (method, variant, config) group, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups: dict[tuple, list[list[tuple[float, float]]]] = {}
    first: dict[tuple, RunRecord] = {}
    for rec in records:
        props_ok = all(rec.props.get(k) == v or (isinstance(v, float) and rec.props.get(k) is not None
                                                 and math.isclose(rec.props[k], v))
                       for k, v in PROPERTY_DEFAULTS.items() if not k.startswith("eval_"))
        label = rec.method + ("" if rec.variant == "default" else f"/{rec.variant}") + ("" if props_ok else "*")
        key = (rec.task, label, rec.config_hash, rec.version)
        groups.setdefault(key, []).append(_history(rec.path))
        first.setdefault(key, rec)
    names = {}
    for key in groups:
        same = [k for k in groups if k[:2] == key[:2]]
        if len(same) > 1 and key not in names:
            cells = [Cell(k[0], first[k].method, first[k].variant, "default", {}, k[3], k[2], runs=[(first[k], {})])
                     for k in same]
            names.update({k: f"{k[1]} [{d}]" for k, d in zip(same, _differences(cells))})
    if not groups:
        return None
    tasks = [t for t in TASK_TITLES if any(k[0] == t for k in groups)] + sorted(
        {k[0] for k in groups} - set(TASK_TITLES))
    ncol = min(3, len(tasks))
    nrow = math.ceil(len(tasks) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.6 * nrow), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        keys = [k for k in groups if k[0] == task]
        if not any(c for k in keys for c in groups[k]):
            ax.text(0.5, 0.5, "no finished training episodes yet", ha="center", va="center", transform=ax.transAxes)
        for key in sorted(keys, key=lambda k: (k[1], k[2])):
            curves = [c for c in groups[key] if c]
            if not curves:
                continue
            grid = np.unique(np.concatenate([np.array([p[0] for p in c]) for c in curves]))
            ys = []
            for c in curves:
                x, y = np.array([p[0] for p in c]), np.array([p[1] for p in c])
                yi = np.interp(grid, x, y)
                yi[(grid < x[0]) | (grid > x[-1])] = np.nan
                ys.append(yi)
            ys = np.array(ys)
            n = np.sum(~np.isnan(ys), axis=0)
            mean = np.nanmean(np.where(n > 0, ys, 0.0), axis=0)
            std = np.nanstd(np.where(n > 0, ys, 0.0), axis=0, ddof=0)
            label = names.get(key, key[1]) + f" (n={len(curves)})"
            line, = ax.plot(grid / 1e6, mean, label=label, lw=1.4)
            if len(curves) > 1:
                ax.fill_between(grid / 1e6, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_title(TASK_TITLES.get(task, task))
        ax.set_xlabel("env steps (M)")
        ax.set_ylabel("training success (%)")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    title = "Training success vs env steps (mean ± std over seeds; * = a study setting)"
    fig.suptitle(title if ncol > 1 else title.replace(" (", "\n("), fontsize=10)  # one panel: two lines fit
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


# -- the report ----------------------------------------------------------------------------------------------------
def main_setting(cell: Cell) -> bool:
    """Whether `cell` is in the benchmark's main setting (protocol, camera, tactile model, default eval)."""
    return cell.condition == "default" and all(
        cell.props.get(k) == v or (isinstance(v, float) and cell.props.get(k) is not None
                                   and math.isclose(cell.props[k], v)) for k, v in PROPERTY_DEFAULTS.items())


def statistics_section(cells: list[Cell], out: str) -> tuple[list[str], list[str], list[str]]:
    """Per grid variant: per task and method, mean ± std, IQM with a stratified-bootstrap 95 % interval and the
    sampled-action mean; P(T > Base) per task and over tasks; performance profiles (`bench.stats`, rliable).
    Returns (markdown lines, files written, notes); writes ``stats.json``, ``stats.csv``, ``profiles_*.png``."""
    from . import stats

    groups: dict[str, dict[str, dict[str, Cell]]] = {}
    notes: list[str] = []
    for c in cells:
        if not main_setting(c) or "[" in c.label:
            continue
        groups.setdefault(c.variant, {}).setdefault(c.method, {})[c.task] = c
    if not groups:
        return [], [], []
    md = ["## Statistics", "",
          "Per cell: seeds, mean ± std (ddof=1) and the interquartile mean (IQM) of the per-seed success rates with "
          "its stratified-bootstrap 95 % interval (rliable, 2,000 replicates), mean actions; the mean with sampled "
          "actions beside it. Over tasks: the IQM of the (seeds × tasks) matrix. P(T > Base): the probability that "
          "a T run beats a Base run on a random task (rliable), with its 95 % interval.", ""]
    rows_csv, out_json, written = [], {}, []
    pct = lambda v: f"{100 * v:.1f}"  # noqa: E731
    for variant in sorted(groups):
        methods = groups[variant]
        vjson = out_json.setdefault(variant, {"cells": [], "improvement": []})
        md += [f"### {'protocol default' if variant == 'default' else variant}", "",
               "| task | method | seeds | seen mean ± std | seen IQM [95 % CI] | seen sampled | unseen mean ± std | "
               "unseen IQM [95 % CI] | unseen sampled |", "|---|---|---|---|---|---|---|---|---|"]
        for method in _method_order(methods):
            for task, cell in sorted(methods[method].items()):
                row = [TASK_TITLES.get(task, task), _display(method), str(len(cell.runs))]
                entry = {"task": task, "method": method, "seeds": cell.seeds()}
                for split in SPLITS:
                    vals = [v for v in cell.scores(split) if v is not None]
                    samp = [v for v in cell.scores(split, sampled=True) if v is not None]
                    if not vals:
                        row += ["-", "-", "-"]
                        continue
                    mean = float(np.mean(vals))
                    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else None
                    q, lo, hi = stats.iqm_ci(np.array(vals)[:, None])
                    row += [pct(mean) + ("" if std is None else f" ± {pct(std)}"), f"{pct(q)} [{pct(lo)}, {pct(hi)}]",
                            pct(float(np.mean(samp))) if samp else "-"]
                    entry[split] = {"mean": mean, "std": std, "iqm": q, "ci": [lo, hi], "scores": vals,
                                    "sampled_mean": float(np.mean(samp)) if samp else None, "sampled_scores": samp}
                    rows_csv.append([variant, task, method, split, len(vals), mean, "" if std is None else std,
                                     q, lo, hi, entry[split]["sampled_mean"] if samp else ""])
                vjson["cells"].append(entry)
                md.append("| " + " | ".join(row) + " |")
        md.append("")
        if "t" in methods and "base" in methods:
            tasks = sorted(set(methods["t"]) & set(methods["base"]))
            md += ["| P(T > Base) | seeds (T / Base) | seen [95 % CI] | unseen [95 % CI] |", "|---|---|---|---|"]
            for scope in tasks + (["over tasks"] if len(tasks) > 1 else []):
                scope_tasks = tasks if scope == "over tasks" else [scope]
                cells_t = [methods["t"][t] for t in scope_tasks]
                cells_b = [methods["base"][t] for t in scope_tasks]
                row = [TASK_TITLES.get(scope, scope), ""]
                imp = {"scope": scope}
                for split in SPLITS:
                    st = {c.task: [v for v in c.scores(split) if v is not None] for c in cells_t}
                    sb = {c.task: [v for v in c.scores(split) if v is not None] for c in cells_b}
                    nt, nb = min(len(v) for v in st.values()), min(len(v) for v in sb.values())
                    row[1] = f"{nt} / {nb}"
                    if nt < 1 or nb < 1:
                        row.append("-")
                        continue
                    x = stats.score_matrix(st, scope_tasks, nt)
                    y = stats.score_matrix(sb, scope_tasks, nb)
                    p_, lo, hi = stats.probability_of_improvement(x, y)
                    row.append(f"{p_:.2f} [{lo:.2f}, {hi:.2f}]")
                    imp[split] = {"p": p_, "ci": [lo, hi], "seeds": [nt, nb]}
                    if scope == "over tasks":
                        qt, qb = stats.iqm_ci(x), stats.iqm_ci(y)
                        imp[split]["iqm_t"], imp[split]["iqm_base"] = qt, qb
                vjson["improvement"].append(imp)
                md.append("| " + " | ".join(row) + " |")
            md.append("")
        for split in SPLITS:
            score_dict = {}
            for method, by_task in methods.items():
                tasks = sorted(by_task)
                per = {t: [v for v in by_task[t].scores(split) if v is not None] for t in tasks}
                n = min((len(v) for v in per.values()), default=0)
                if n:
                    score_dict[_display(method)] = stats.score_matrix(per, tasks, n)
            if score_dict and sum(len(v) for v in score_dict.values()) > 1:
                path = os.path.join(out, f"profiles_{variant}_{split}.png")
                stats.performance_profiles(score_dict, path)
                written.append(path)
                md += [f"![performance profiles, {variant}, {split}](profiles_{variant}_{split}.png)", ""]
    p = os.path.join(out, "stats.csv")
    atomic_write_text(p, _csv(["variant", "task", "method", "split", "seeds", "mean", "std", "iqm", "ci_low",
                               "ci_high", "sampled_mean"], rows_csv))
    written.append(p)
    p = os.path.join(out, "stats.json")
    atomic_write_text(p, json.dumps(out_json, indent=1, sort_keys=True) + "\n")
    written.append(p)
    return md, written, notes


def write_report(roots, out: str) -> list[str]:
    roots = [roots] if isinstance(roots, str) else list(roots)
    records, notes = find_runs(roots)
    if not records:
        raise FileNotFoundError(f"no run folders (with a config.json) below {', '.join(roots)}")
    cells, cell_notes = build_cells(records)
    tables, table_notes = build_tables(cells)
    os.makedirs(out, exist_ok=True)
    written = []
    unknown = [r for r in records if r.version == "unknown" and r.results]
    no_eval = [r for r in records if not r.results]
    md = [f"# Benchmark report", "",
          f"{len(records)} run folders below {', '.join(roots)}; {len(cells)} cells. Success rate in %, mean ± std "
          "(sample std, ddof=1) over seeds of each seed's deterministic success rate; the paper's number "
          "(4 seeds, 100 episodes per split, Isaac Gym) beside ours. `missing`: no run of ours for that cell.", ""]
    for name in ("table2", "table3", "table4", "table5", "table6", "table7"):
        t = tables[name]
        md += [f"## {t['title']}", ""]
        if t.get("note"):
            md += [f"Note: {t['note']}.", ""]
        md += [_md_table(HEADER, t["md"]), ""]
        p = os.path.join(out, f"{name}.csv")
        atomic_write_text(p, _csv(CSV_HEADER, t["csv"]))
        written.append(p)
    stats_md, stats_written, stats_notes = statistics_section(cells, out)
    md += stats_md
    written += stats_written
    old = [r for r in records if r.props.get("protocol", 1) < PROPERTY_DEFAULTS["protocol"]]
    if old:
        stats_notes.append(f"{len(old)} run(s) were trained under protocol 1 (the mount follows the object, asymmetric "
                           "critic, no original noise): they stay out of the tables of the benchmark protocol: "
                           + ", ".join(r.path for r in old))
    all_notes = notes + cell_notes + table_notes + stats_notes
    if unknown:
        all_notes.append(f"{len(unknown)} run(s) have no bench.json, so their code version is 'unknown' (evaluated "
                         "by a plain `vtdex eval`; their protocol is that eval's episodes): "
                         + ", ".join(r.path for r in unknown))
    if no_eval:
        all_notes.append(f"{len(no_eval)} run(s) have no evaluation yet (training or unevaluated; only in the "
                         "figure): " + ", ".join(r.path for r in no_eval))
    if all_notes:
        md += ["## Notes", ""] + [f"- {n}" for n in all_notes] + [""]
    cell_rows = []
    for c in cells:
        sm, ss, n = c.stat("seen")
        um, us, nu = c.stat("unseen")
        cell_rows.append([c.task, c.method, c.variant, c.condition, c.label, json.dumps(c.props, sort_keys=True),
                          "" if sm is None else round(sm, 3), "" if ss is None else round(ss, 3),
                          "" if um is None else round(um, 3), "" if us is None else round(us, 3), max(n, nu),
                          " ".join(map(str, c.seeds())), c.episodes("seen"), c.episodes("unseen"), c.version,
                          c.config_hash, " ".join(r.path for r, _ in c.runs)])
    p = os.path.join(out, "cells.csv")
    atomic_write_text(p, _csv(["task", "method", "variant", "eval", "label", "properties", "seen_mean", "seen_std",
                               "unseen_mean", "unseen_std", "n_seeds", "seeds", "episodes_seen", "episodes_unseen",
                               "version", "config_hash", "runs"], cell_rows))
    written.append(p)
    fig = figure3(records, os.path.join(out, "figure3.png"))
    if fig:
        md += ["## Figure 3", "", "![Figure 3](figure3.png)", ""]
        written.append(fig)
    p = os.path.join(out, "tables.md")
    atomic_write_text(p, "\n".join(md) + "\n")
    written.insert(0, p)
    return written
