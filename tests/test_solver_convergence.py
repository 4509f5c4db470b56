"""Free-object tasks: the solver converges in impacts, so no spurious spin is rewarded."""

import dataclasses

import numpy as np
import pytest

from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task


def max_spin_under_random_actions(task_name: str, **overrides) -> float:
    task = make_task(task_name)
    task.config = dataclasses.replace(task.config, **overrides)
    env = VTDexEnv(task, EnvConfig(num_envs=16, seed=0, nthread=1))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    peak = 0.0
    for _ in range(150):
        env.step(rng.uniform(-1, 1, (16, env.num_actions)).astype(np.float32))
        peak = max(peak, float(np.abs(env.task.object_angvel(env)).max()))
    env.close()
    return peak


def test_inhand_object_never_spins_faster_than_a_hand_can_turn_it():
    """Under random actions the object's fastest rotation stays below 25 rad/s (about 17 with a converged
    solver); with the earlier 30 / 15 solver iterations the same rollout produced a 50-120 rad/s spin."""
    assert max_spin_under_random_actions("inhand_reorient") < 25.0
    old = max_spin_under_random_actions("inhand_reorient", solver_iterations=30, solver_ls_iterations=15)
    assert old > 40.0, f"the unconverged solver no longer shows the spurious spin ({old:.1f} rad/s): re-measure"


@pytest.mark.parametrize("task", ["table_reorient", "inhand_reorient"])
def test_free_object_tasks_use_the_converging_solver(task):
    env = VTDexEnv(make_task(task), EnvConfig(num_envs=1, seed=0, nthread=1))
    assert env.model.opt.iterations == 100 and env.model.opt.ls_iterations == 50
    env.close()
