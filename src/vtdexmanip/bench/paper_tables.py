"""The paper's Tables 2-7 (success rate in %, mean and std over 4 seeds, 100 episodes per split), entered
by hand from the paper's text (VTDexManip, ICLR 2025; `reference/paper.txt`). Numbers only.

Each row names what it measured as a `match` of run properties (see `bench.cells.PROPERTY_DEFAULTS`):
task ("mean" = the six-task mean of Table 3), method, camera, tactile threshold / noise / hysteresis /
mask at training, evaluation overrides (eval_noise, eval_hysteresis, ...) and, where the paper's runs
differ in something a run folder does not show (the pretraining threshold of Table 5), the grid variant.
"""

from __future__ import annotations

TASK_TITLES = {"bottle_cap": "BottleCap Turning", "faucet": "Faucet Screwing", "lever": "Lever Sliding",
               "table_reorient": "Table Reorientation", "inhand_reorient": "In-hand Reorientation",
               "handover": "Bimanual Hand-over"}
TASKS = tuple(TASK_TITLES)


def _r(label, match, seen, unseen):
    return {"label": label, "match": match, "seen": seen, "unseen": unseen}


# Table 2: rows task x split, columns Base, T-Pretrain, V-Pretrain, VT-JointPretrain
_T2 = {  # task: {method: (seen mean, seen std, unseen mean, unseen std)}
    "bottle_cap": {"base": (55.9, 5.6, 36.8, 9.4), "t_pretrain": (75.4, 2.9, 68.6, 5.6),
                   "v_pretrain": (70.8, 7.2, 58.5, 14.2), "vt_joint_pretrain": (83.7, 0.9, 81.3, 0.5)},
    "faucet": {"base": (49.0, 12.0, 43.9, 10.5), "t_pretrain": (60.0, 12.3, 51.9, 12.1),
               "v_pretrain": (57.9, 7.0, 51.8, 6.5), "vt_joint_pretrain": (80.1, 1.8, 73.6, 2.1)},
    "lever": {"base": (5.8, 4.4, 2.2, 1.9), "t_pretrain": (53.1, 23.1, 48.3, 20.7),
              "v_pretrain": (27.9, 14.9, 20.5, 10.9), "vt_joint_pretrain": (89.3, 3.6, 79.6, 6.1)},
    "table_reorient": {"base": (51.8, 6.3, 46.7, 7.3), "t_pretrain": (68.8, 1.8, 69.8, 2.3),
                       "v_pretrain": (74.2, 9.4, 69.2, 10.0), "vt_joint_pretrain": (85.0, 1.4, 84.6, 1.1)},
    "inhand_reorient": {"base": (38.1, 2.4, 33.7, 1.6), "t_pretrain": (42.1, 2.7, 35.8, 2.6),
                        "v_pretrain": (55.7, 1.5, 53.5, 1.7), "vt_joint_pretrain": (62.2, 5.0, 55.1, 2.7)},
    "handover": {"base": (8.0, 4.4, 3.3, 1.4), "t_pretrain": (35.0, 10.2, 20.7, 6.0),
                 "v_pretrain": (37.7, 10.9, 23.1, 7.0), "vt_joint_pretrain": (45.5, 1.5, 26.6, 1.9)},
    "mean": {"base": (34.8, 5.8, 27.8, 5.0), "t_pretrain": (55.7, 8.8, 49.2, 9.4),
             "v_pretrain": (54.0, 8.5, 46.1, 8.1), "vt_joint_pretrain": (72.2, 2.4, 66.8, 2.7)},
}

# Table 3: six-task means of 14 methods
_T3 = {"t": (50.8, 2.5, 47.0, 2.1), "v": (24.0, 3.0, 22.2, 2.9), "v_t": (23.6, 2.6, 19.3, 2.9),
       "v_mvp": (35.2, 2.7, 29.4, 2.4), "v_voltron": (40.0, 1.9, 31.7, 1.5), "v_r3m": (37.0, 0.7, 26.2, 2.1),
       "v_clip": (61.3, 1.5, 49.4, 1.8), "v_resnet18": (54.1, 0.5, 46.8, 0.6),
       "vt_mvp": (38.5, 2.5, 35.3, 2.3), "vt_voltron": (39.8, 2.1, 34.7, 2.0), "vt_r3m": (38.9, 2.1, 31.0, 1.5),
       "vt_clip": (65.4, 1.7, 55.9, 1.7), "vt_resnet18": (55.4, 1.9, 44.1, 1.8),
       "vt_joint_pretrain": (74.3, 0.6, 65.7, 0.7)}

BC = {"task": "bottle_cap"}
TABLES: dict[str, dict] = {
    "table2": {"title": "Table 2: success rate (%) of Base, T-Pretrain, V-Pretrain, VT-JointPretrain per task",
               "rows": [_r(f"{TASK_TITLES.get(t, 'Task Mean')} / {m}", {"task": t, "method": m}, v[:2], v[2:])
                        for t, ms in _T2.items() for m, v in ms.items()]},
    "table3": {"title": "Table 3: success rate (%) of 14 methods, mean over the six tasks",
               "rows": [_r(m, {"task": "mean", "method": m}, v[:2], v[2:]) for m, v in _T3.items()]},
    "table4": {"title": "Table 4: BottleCap, viewpoints and RL tactile thresholds", "rows": [
        _r("V-ego (V-Pretrain)", {**BC, "method": "v_pretrain"}, (70.8, 7.2), (58.5, 14.2)),
        _r("V-arm", {**BC, "method": "v_pretrain", "camera": "arm"}, (58.2, 16.9), (58.5, 17.0)),
        _r("V-3rd", {**BC, "method": "v_pretrain", "camera": "third"}, (46.2, 17.6), (37.4, 18.8)),
        _r("VT-arm", {**BC, "method": "vt_joint_pretrain", "camera": "arm"}, (78.0, 4.9), (73.3, 7.0)),
        _r("VT-3rd", {**BC, "method": "vt_joint_pretrain", "camera": "third"}, (82.4, 2.3), (79.4, 4.2)),
        _r("T-1 (T-Pretrain, 0.01 N)", {**BC, "method": "t_pretrain"}, (75.4, 2.9), (68.6, 5.6)),
        _r("T-50 (0.5 N)", {**BC, "method": "t_pretrain", "tac_threshold": 0.5}, (60.8, 9.1), (48.8, 14.4)),
        _r("T-100 (1.0 N)", {**BC, "method": "t_pretrain", "tac_threshold": 1.0}, (64.3, 5.9), (46.6, 9.7)),
        _r("VT-50 (0.5 N)", {**BC, "method": "vt_joint_pretrain", "tac_threshold": 0.5}, (82.9, 1.2), (80.6, 0.2)),
        _r("VT-100 (1.0 N)", {**BC, "method": "vt_joint_pretrain", "tac_threshold": 1.0}, (74.4, 4.8),
           (65.0, 8.8)),
        _r("VT-JointPretrain (ego, 0.01 N)", {**BC, "method": "vt_joint_pretrain"}, (83.7, 0.9), (81.3, 0.5)),
    ]},
    "table5": {"title": "Table 5: BottleCap VT-JointPretrain, pretraining threshold (V) x RL force threshold (N)",
               "rows": [
                   _r(f"pretrain {pv} / RL {rl} N",
                      {**BC, "method": "vt_joint_pretrain", "variant": f"pt{pv}-rl{rl}", "tac_threshold": rl},
                      vals[2 * k], vals[2 * k + 1])
                   for pv, vals in (("0.2V", ((83.7, 0.9), (81.3, 0.5), (82.9, 1.2), (80.6, 0.2), (74.4, 4.8),
                                              (65.0, 8.8))),
                                    ("0.55V", ((80.5, 6.7), (77.8, 6.3), (85.3, 5.1), (82.3, 2.1), (82.5, 4.3),
                                               (81.6, 4.2))),
                                    ("0.75V", ((81.6, 3.5), (79.3, 5.1), (86.4, 3.8), (84.2, 3.0), (80.8, 4.4),
                                               (77.8, 7.2))))
                   for k, rl in enumerate((0.01, 0.5, 1.0))]},
    "table6": {"title": "Table 6: BottleCap VT-JointPretrain, tactile noise sigma at deployment (v1: trained "
                        "without noise; v2: + hysteresis 0.01-0.5 N; v3: trained with noise 0.1 N)",
               "note": "row v1 lists five numbers in the paper's text; the unseen value at sigma = 1 N is missing",
               "rows": [
                   *[_r(f"v1 sigma={s} N", {**BC, "method": "vt_joint_pretrain", "eval_noise": s}, se, un)
                     for s, se, un in ((0.01, (60.3, 7.8), (62.7, 6.0)), (0.1, (37.0, 10.9), (33.7, 6.4)),
                                       (1.0, (34.4, 10.2), None))],
                   *[_r(f"v2 sigma={s} N", {**BC, "method": "vt_joint_pretrain", "eval_noise": s,
                                            "eval_hysteresis": [0.01, 0.5]}, se, un)
                     for s, se, un in ((0.01, (83.8, 1.4), (81.2, 0.8)), (0.1, (79.1, 1.4), (79.9, 2.2)),
                                       (1.0, (41.2, 10.1), (40.7, 4.8)))],
                   *[_r(f"v3 sigma={s} N", {**BC, "method": "vt_joint_pretrain", "tac_noise": 0.1,
                                            "eval_noise": s}, se, un)
                     for s, se, un in ((0.01, (84.6, 4.6), (81.7, 9.6)), (0.1, (87.1, 4.2), (84.6, 7.8)),
                                       (1.0, (86.8, 5.5), (83.8, 8.1)))]]},
    "table7": {"title": "Table 7: BottleCap, one modality after joint pretraining", "rows": [
        _r("V-Pretrain", {**BC, "method": "v_pretrain"}, (70.8, 7.2), (58.5, 14.2)),
        _r("VT-JointPretrain-MaskT", {**BC, "method": "vt_joint_pretrain", "mask": "tac"}, (73.3, 2.9), (65.7, 5.0)),
        _r("T-Pretrain", {**BC, "method": "t_pretrain"}, (75.4, 2.9), (68.6, 5.6)),
        _r("VT-JointPretrain-MaskV", {**BC, "method": "vt_joint_pretrain", "mask": "vis"}, (72.6, 2.7), (66.1, 7.0)),
        _r("VT-JointPretrain", {**BC, "method": "vt_joint_pretrain"}, (83.7, 0.9), (81.3, 0.5)),
    ]},
}


def paper_cell(table: str, task: str, method: str) -> dict | None:
    """The paper's row of `table` (table2 / table3) for one task (or "mean") and method."""
    for row in TABLES[table]["rows"]:
        if row["match"].get("task") == task and row["match"].get("method") == method:
            return row
    return None
