import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture
def numpy_reset_draws(monkeypatch):
    """Torch mode draws its reset noise on the device from its own generator (other numbers than numpy's);
    for comparisons of the two modes it replays the numpy mode's draws (its seeded `env.rng`), copied to
    the device."""
    from vtdexmanip.tasks.base import VTDexEnv

    numpy_draws = VTDexEnv.uniform

    def replay(env, low, high, shape):
        if env.array_backend != "torch":
            return numpy_draws(env, low, high, shape)
        return torch.as_tensor(env.rng.uniform(low, high, size=shape), device=env.sim.qpos.device)

    monkeypatch.setattr(VTDexEnv, "uniform", replay)
