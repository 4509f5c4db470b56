"""The reward contract: tasks return unscaled terms, the env scales them by the config's `reward_scales`,
adds the shared `action` / `success` terms and sums them; `episode_length` comes from the config only."""

import dataclasses

import numpy as np
import pytest

from vtdexmanip.tasks.base import SHARED_TERMS, EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import TASK_MODULES, get_task_class, make_task, task_table


def _env(name, n=2, config=None, **kw):
    return VTDexEnv(make_task(name, config), EnvConfig(num_envs=n, seed=0, nthread=1, **kw))


def _rollout(env, steps, seed=3):
    rng = np.random.default_rng(seed)
    env.reset(seed=5)
    out = []
    for _ in range(steps):
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, size=(env.num_envs, env.num_actions)))
        out.append((reward, info["reward_terms"]))
    return out


@pytest.mark.parametrize("name", list(TASK_MODULES))
def test_scaled_terms_sum_to_the_env_reward(name):
    env = _env(name)
    scales = env.task.config.reward_scales
    for reward, terms in _rollout(env, 12):
        assert list(terms) == list(scales)  # every term logged, in the scales' order
        np.testing.assert_array_equal(reward, np.sum(list(terms.values()), axis=0).astype(np.float32))
    raw = env.task.reward_terms(env)  # the task's own terms are unscaled and never the shared ones
    assert not set(raw) & set(SHARED_TERMS) and set(raw) | set(SHARED_TERMS) >= set(scales)
    scaled = env.reward_terms()
    for k, v in raw.items():
        np.testing.assert_array_equal(scaled[k], scales[k] * v)
    env.close()


@pytest.mark.parametrize("name,term", [("bottle_cap", "tip_height"), ("table_reorient", "distance"), ("lever", "palm")])
def test_changing_a_scale_changes_the_reward_accordingly(name, term):
    base_cfg = get_task_class(name).default_config()
    changed = dataclasses.replace(base_cfg, reward_scales={**base_cfg.reward_scales,
                                                           term: 3.0 * base_cfg.reward_scales[term] + 1.0})
    a, b = _env(name), _env(name, config=changed)
    for (ra, ta), (rb, tb) in zip(_rollout(a, 8), _rollout(b, 8)):
        for k in ta:
            if k != term:
                np.testing.assert_array_equal(ta[k], tb[k])
        old, new = base_cfg.reward_scales[term], changed.reward_scales[term]
        unscaled = ta[term] / old  # the two rollouts are the same; only the reward differs
        np.testing.assert_allclose(tb[term], new * unscaled, rtol=1e-12)
        np.testing.assert_allclose(rb, ra + (new - old) * unscaled, rtol=1e-5, atol=1e-4)
        assert not np.array_equal(ra, rb)
    a.close(), b.close()


def test_the_shared_terms_come_from_the_env():
    cfg = get_task_class("bottle_cap").default_config()
    cfg = dataclasses.replace(cfg, reward_scales={**cfg.reward_scales, "action": 0.5})
    env = _env("bottle_cap", config=cfg)
    env.reset(seed=0)
    env.last_actions[:] = [[0.5] * 20, [0.0] * 20]
    env.success_buf[:] = [False, True]
    terms = env.reward_terms()
    np.testing.assert_allclose(terms["action"], [-0.5 * 20 * 0.25, 0.0])
    assert terms["success"].tolist() == [0.0, 5.0]
    env.close()


def test_reward_scales_must_name_every_term():
    cfg = get_task_class("faucet").default_config()
    for scales in ({k: v for k, v in cfg.reward_scales.items() if k != "angle"},  # a task term without a scale
                   {**cfg.reward_scales, "no_such_term": 1.0}):
        env = _env("faucet", config=dataclasses.replace(cfg, reward_scales=scales))
        env.reset(seed=0)
        with pytest.raises(ValueError, match="reward_scales"):
            env.step(np.zeros((env.num_envs, env.num_actions)))
        env.close()
    # shared terms are optional: without "action" there is no action term
    env = _env("faucet", config=dataclasses.replace(cfg, reward_scales={k: v for k, v in cfg.reward_scales.items()
                                                                        if k != "action"}))
    env.reset(seed=0)
    assert "action" not in env.step(np.zeros((env.num_envs, env.num_actions)))[4]["reward_terms"]
    env.close()


@pytest.mark.parametrize("name", list(TASK_MODULES))
def test_episode_length_has_one_source(name):
    cls = get_task_class(name)
    assert cls.episode_length == cls.default_config().episode_length
    assert {r["task"]: r["episode_length"] for r in task_table()}[name] == cls.default_config().episode_length
    short = dataclasses.replace(cls.default_config(), episode_length=3)
    env = _env(name, n=1, config=short)
    assert env.task.episode_length == 3 and env.episode_length == 3
    env.reset(seed=0)
    lengths = []
    for _ in range(3):
        env.step(np.zeros((1, env.num_actions)))
        if env.last_episode is not None:
            lengths += env.last_episode["length"].tolist()
    assert lengths and max(lengths) <= 3  # the config's 3 steps, not the default's hundreds
    with pytest.raises(AttributeError, match="config"):
        env.task.episode_length = 10
    env.close()
