"""The offset from the hand to the part it must touch, over objects and resets, for each hand placement.

    python scripts/placement_offsets.py [--resets 20] [--json out.json]

For BottleCap (the cap body's origin on its axis), Faucet (the handle's grip site) and Lever (the handle site),
it builds each split with `--resets` envs per object, resets them with the task's own noise and prints, per
placement ("task": one mount per task; "object": the mount follows the object) and split, the range (min..max,
cm) of the palm-to-part vector along x (the fingers), y and z, and the spread of its z across objects alone.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

PART = {"bottle_cap": ("body", "cap"), "faucet": ("site", "handle_grip"), "lever": ("site", "handle")}


def offsets(task_name: str, placement: str, split: str, resets: int) -> dict:
    import mujoco

    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import make_task

    task = make_task(task_name, overrides={"placement": placement})
    n_obj = len(task.objects(split))
    env = VTDexEnv(task, EnvConfig(num_envs=n_obj * resets, split=split, seed=0, nthread=1))
    env.reset(seed=3)
    kind, name = PART[task_name]
    rows = []
    for i in range(env.num_envs):
        model = env.object_models[env.object_index[i]]
        data = env.sim.get_data(i) if hasattr(env.sim, "get_data") else None
        if data is None:
            raise RuntimeError("the cpu back end is needed")
        mujoco.mj_kinematics(model, data)
        palm = data.xpos[model.body("rh/robot0:palm").id]
        part = data.xpos[model.body(name).id] if kind == "body" else data.site_xpos[model.site(name).id]
        rows.append(palm - part)
    d = 100 * np.array(rows)  # cm
    per_obj_z = [d[env.object_index == k, 2].mean() for k in range(n_obj)]
    return {"x": [round(float(d[:, 0].min()), 2), round(float(d[:, 0].max()), 2)],
            "y": [round(float(d[:, 1].min()), 2), round(float(d[:, 1].max()), 2)],
            "z": [round(float(d[:, 2].min()), 2), round(float(d[:, 2].max()), 2)],
            "z_objects": [round(float(min(per_obj_z)), 2), round(float(max(per_obj_z)), 2)]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resets", type=int, default=20)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    out = {}
    print("| task | placement | split | x range (cm) | y range (cm) | z range (cm) | z over objects (cm) |")
    print("|---|---|---|---|---|---|---|")
    for task in PART:
        for placement in ("object", "task"):
            for split in ("seen", "unseen"):
                r = offsets(task, placement, split, args.resets)
                out[f"{task}/{placement}/{split}"] = r
                span = lambda v: f"{v[0]:.1f} .. {v[1]:.1f} ({v[1] - v[0]:.1f})"  # noqa: E731
                print(f"| {task} | {placement} | {split} | {span(r['x'])} | {span(r['y'])} | {span(r['z'])} | "
                      f"{span(r['z_objects'])} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
