"""Every object family compiles to one model layout per task, and its hidden geom slots stay inert
(massless, invisible, outside the drawn groups, colliding with nothing the task uses)."""

import numpy as np
import pytest

from vtdexmanip.sim.objects import split_of
from vtdexmanip.tasks.base import EnvConfig
from vtdexmanip.tasks.registry import available_tasks, make_task

LAYOUT = ("nq", "nv", "nu", "nbody", "ngeom", "nsite", "nsensordata", "nmocap", "njnt", "ntendon", "nbvh")


def models(name):
    task = make_task(name)
    objs = task.objects("seen") + task.objects("unseen")
    return [task.build_spec(o, EnvConfig()).compile() for o in objs]


@pytest.mark.parametrize("name", sorted(available_tasks()))
def test_one_layout_and_inert_hidden_slots(name):
    ms = models(name)
    for m in ms[1:]:
        assert [getattr(m, f) for f in LAYOUT] == [getattr(ms[0], f) for f in LAYOUT]
    drawn_bits, n_hidden = 0, 0
    for m in ms:
        hidden = (m.geom_rgba[:, 3] == 0) & (m.geom_group == 3)
        drawn_bits |= int(np.bitwise_or.reduce(m.geom_contype[~hidden]))
        n_hidden += int(hidden.sum())
        for g in np.flatnonzero(hidden):
            assert m.geom_size[g].max() <= 1e-3
            assert m.geom_contype[g] in (0, 2, 8) and m.geom_conaffinity[g] in (2, 8)
    assert n_hidden > 0 or name == "bottle_cap"
    for m in ms:  # a hidden slot's bits never meet a visible geom's contype
        hidden = (m.geom_rgba[:, 3] == 0) & (m.geom_group == 3)
        assert not any(int(m.geom_conaffinity[g]) & drawn_bits for g in np.flatnonzero(hidden))


def test_split_of_names_the_splits():
    assert split_of((1,), (2,), "seen") == (1,) and split_of((1,), (2,), "unseen") == (2,)
    with pytest.raises(ValueError, match="unknown split 'test'; use 'seen' or 'unseen'"):
        split_of((1,), (2,), "test")
