"""The physics interface tasks run on, and its two back ends.

A back end holds N simulations of one task (one object model per simulation, same layout) and
exposes batched host arrays that tasks read and write between steps:

    qpos (N, nq), qvel (N, nv), ctrl (N, nu), mocap_pos (N, nmocap, 3), mocap_quat (N, nmocap, 4)
    sim["sensordata"] (N, nsensordata) and the task's `sim_outputs` (e.g. "site_xpos" (N, nsite, 3))
    failed (N,) bool: simulations whose last step failed
    step(nstep), forward(ids=None), reset(ids), warning_counts(), get_state(), set_state(state), get_data(i)

After `step` the derived fields and sensors describe the new state (`mjSTAGE_ACC`); `reset` restores each
simulation's model defaults without a forward (the caller writes the state, then calls `forward`).

    cpu   `sim.batch.BatchSim`: C MuJoCo, one `mujoco.batch.Batch` call per policy step, float64
    warp  `sim.warp_sim.WarpSim`: MuJoCo Warp, one world per simulation, on a Warp device, float32;
          with ``arrays="torch"`` the arrays above are torch tensors on that device instead of host mirrors
          (`EnvConfig.array_backend`), and `warning_counts()` / `failed` are device tensors too
"""

from __future__ import annotations

from typing import Protocol

import mujoco
import numpy as np

BACKENDS = ("cpu", "warp")


class PhysicsBackend(Protocol):
    nsim: int
    model: mujoco.MjModel
    models: list[mujoco.MjModel]
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    mocap_pos: np.ndarray | None
    mocap_quat: np.ndarray | None
    failed: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray: ...
    def step(self, nstep: int) -> None: ...
    def forward(self, ids=None) -> None: ...
    def reset(self, ids) -> None: ...
    def warning_counts(self) -> np.ndarray: ...
    def get_state(self) -> dict[str, np.ndarray]: ...
    def set_state(self, state: dict[str, np.ndarray]) -> None: ...
    def get_data(self, i: int) -> mujoco.MjData: ...


def make_sim(backend: str, models: list[mujoco.MjModel], nthread: int = 0, outputs: tuple[str, ...] = (),
             device: str | None = None, **warp_options) -> PhysicsBackend:
    """A back end by name: "cpu" (C MuJoCo, `device` must be None or "cpu") or "warp" (MuJoCo Warp on `device`)."""
    if backend == "cpu":
        if device not in (None, "cpu"):
            raise ValueError(f"the cpu back end (C MuJoCo) runs on the CPU only; device {device!r} needs --backend warp")
        from .batch import BatchSim

        return BatchSim(models, nthread=nthread, outputs=outputs)
    if backend == "warp":
        from .warp_sim import WarpSim

        return WarpSim(models, nthread=nthread, outputs=outputs, device=device, **warp_options)
    raise ValueError(f"unknown physics back end {backend!r}; choose one of {', '.join(BACKENDS)}")
