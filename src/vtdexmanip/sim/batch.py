"""Batched CPU stepping: N simulations advanced by one `mujoco.batch.Batch` call per policy step.

Each simulation may run a different object: the task compiles one model per object from
one spec template (same layout, other sizes) and the batch runs model ``models[i]`` in
simulation ``i`` (`Batch.set_models`).
"""

from __future__ import annotations

import mujoco
import mujoco.batch
import numpy as np

STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")


class BatchSim:
    def __init__(self, models: list[mujoco.MjModel], nthread: int = 0, outputs: tuple[str, ...] = ()):
        if not models:
            raise ValueError("BatchSim needs at least one model")
        self.models = list(models)
        self.model = self.models[0]
        self.nsim = len(self.models)
        self.batch = mujoco.batch.Batch(self.model, nsim=self.nsim, nthread=nthread, persistent=True)
        if any(m is not self.model for m in self.models):
            self.batch.set_models(self.models)
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self.mocap_pos = self.batch.bind("mocap_pos") if self.model.nmocap else None
        self.mocap_quat = self.batch.bind("mocap_quat") if self.model.nmocap else None
        self.outputs = {name: self.batch.bind(name) for name in ("sensordata",) + tuple(outputs)}
        self.failed = np.zeros(self.nsim, dtype=bool)
        """Simulations in which MuJoCo raised during the last step (they kept their old state)."""

    @property
    def nthread(self) -> int:
        return self.batch.nthread

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]

    def step(self, nstep: int) -> None:
        """Advance every simulation by `nstep` substeps; sensors and kinematics describe the new state."""
        self.failed[:] = False
        try:
            self.batch.step(nstep=nstep, stage=mujoco.mjtStage.mjSTAGE_ACC)
        except mujoco.batch.SimulationError as err:
            self.failed[np.asarray(err.ids)] = True

    def forward(self, ids=None) -> None:
        self.batch.forward(ids=ids)

    def reset(self, ids) -> None:
        self.batch.reset(ids=ids, stage=mujoco.mjtStage.mjSTAGE_NONE)

    def warning_counts(self) -> np.ndarray:
        """(nsim,) total MuJoCo warnings raised so far per simulation."""
        warning = np.asarray(self.batch.warning)
        return warning.reshape(self.nsim, -1, 2)[:, :, 1].sum(axis=1)  # mjWarningStat: (lastinfo, number)

    def get_state(self) -> dict[str, np.ndarray]:
        state = {}
        for name in STATE_FIELDS:
            try:
                state[name] = np.array(self.batch.bind(name))
            except Exception:  # a field this model does not have (e.g. act)
                continue
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for name, value in state.items():
            self.batch.bind(name)[:] = value
        self.forward()

    def get_data(self, i: int) -> mujoco.MjData:
        return self.batch.get_data(i)
