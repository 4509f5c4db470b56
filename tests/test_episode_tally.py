"""Which episodes an evaluation counts (`rl.evaluate.EpisodeTally`): every env's first episodes, whatever their
lengths, so that short episodes are not over-counted."""

from __future__ import annotations

import numpy as np
import pytest

from vtdexmanip.rl.evaluate import EpisodeTally


def test_a_fast_failing_env_does_not_crowd_out_a_slow_success():
    # one object, two envs: env 0 drops its object every 10 steps, env 1 succeeds once after 100 steps
    tally = EpisodeTally(num_envs=2, num_objects=1, episodes=2)
    for t in range(1, 101):
        if t % 10 == 0 and not tally.complete:
            tally.add([0], [0], [False], [0.1])
        if t == 100:
            tally.add([1], [0], [True], [1.0])
    assert tally.complete
    kept = tally.kept()[0]
    assert [(r, env, ok) for r, env, ok, _ in kept] == [(0, 0, False), (0, 1, True)]  # 50 %, not 0 %
    # (the first two episodes to finish were both env 0's failures)


def test_rounds_fill_every_object_and_keep_exactly_the_asked_episodes():
    # 6 envs over 3 objects (env i shows object i % 3): 5 episodes per object -> 3 rounds of 2 envs
    tally = EpisodeTally(num_envs=6, num_objects=3, episodes=5)
    assert tally.quota.tolist() == [3] * 6
    rng = np.random.default_rng(0)
    while not tally.complete:
        ids = rng.permutation(6)[: rng.integers(1, 7)]
        tally.add(ids, ids % 3, ids < 3, np.zeros(len(ids)))
    kept = tally.kept()
    assert [len(k) for k in kept] == [5, 5, 5]
    for obj, episodes in enumerate(kept):
        assert all(env % 3 == obj for _, env, _, _ in episodes)
        assert [r for r, _, _, _ in episodes] == [0, 0, 1, 1, 2]  # round by round; the last round partly
        assert [env for _, env, _, _ in episodes] == [obj, obj + 3, obj, obj + 3, obj]
    assert tally.done.tolist() == [3] * 6  # no env counts more than its rounds
    counts, successes, progress = tally.per_object()
    assert counts.tolist() == [5, 5, 5] and successes.tolist() == [3, 3, 3]  # env obj succeeds, env obj + 3 fails
    assert progress.tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="2 envs cannot show all 3 objects"):
        EpisodeTally(num_envs=2, num_objects=3, episodes=2)


def test_uneven_envs_each_object_still_gets_its_episodes():
    # 5 envs over 3 objects: objects 0 and 1 have two envs (2 rounds), object 2 one env (4 rounds)
    tally = EpisodeTally(num_envs=5, num_objects=3, episodes=4)
    assert tally.quota.tolist() == [2, 2, 4, 2, 2]
    while not tally.complete:
        ids = np.arange(5)
        tally.add(ids, ids % 3, np.ones(5, bool), np.zeros(5))
    assert [len(k) for k in tally.kept()] == [4, 4, 4]
