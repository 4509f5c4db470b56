"""The physics back-end interface and the warp back end's per-world object mapping (no kernels run)."""

from __future__ import annotations

import numpy as np
import pytest

from vtdexmanip.sim.backend import BACKENDS, make_sim
from vtdexmanip.tasks.base import EnvConfig
from vtdexmanip.tasks.registry import make_task


def _models(task_name: str, names=None):
    task = make_task(task_name)
    objs = [o for o in task.objects("seen") if names is None or o.name in names]
    return [task.build_spec(o, EnvConfig()).compile() for o in objs]


def test_backend_names_and_errors():
    assert BACKENDS == ("cpu", "warp")
    models = _models("bottle_cap")[:2]
    with pytest.raises(ValueError, match="unknown physics back end 'gpu'"):
        make_sim("gpu", models)
    with pytest.raises(ValueError, match="runs on the CPU only"):
        make_sim("cpu", models, device="cuda:0")
    sim = make_sim("cpu", models, nthread=1)
    assert sim.qpos.shape == (2, models[0].nq)


def test_structure_groups_per_task():
    pytest.importorskip("mujoco_warp")
    import mujoco_warp

    from vtdexmanip.sim.warp_sim import _batchable_fields, structure_groups

    batchable = _batchable_fields(mujoco_warp)
    assert {"geom_size", "geom_pos", "body_mass", "qpos0"} <= batchable and "geom_type" not in batchable
    # bottles differ only in sizes, positions, masses, colours: one group, per-world fields
    models = _models("bottle_cap")
    groups, per_world, structural = structure_groups(models, batchable)
    assert len(groups) == 1 and structural == []
    assert {"geom_size", "geom_pos", "body_mass", "geom_rbound"} <= set(per_world)
    # free objects of different primitives: one group per geom-type signature, each world exactly once
    models = _models("table_reorient")
    groups, per_world, structural = structure_groups(models, batchable)
    assert "geom_type" in structural and 1 < len(groups) <= len(models)
    assert sorted(np.concatenate(groups).tolist()) == list(range(len(models)))
    for ids in groups:
        types = {models[i].geom_type.tobytes() for i in ids}
        assert len(types) == 1
