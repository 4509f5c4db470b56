"""Batched CPU stepping: N simulations advanced by `mujoco.batch.Batch` calls, one per layout group.

Each simulation may run a different object: the task compiles one model per object from
one spec template (same joints, sites and sensors, other sizes) and the batch runs model
``models[i]`` in simulation ``i`` (`Batch.set_models`).

`Batch.set_models` needs models that give `MjData` the same layout (the sizes of every array it
holds). Objects of one procedural family do; two user meshes, or two bottles built from meshes,
usually do not: `MjData.bvh_active` holds one entry per bounding-volume node, and a mesh has about
two nodes per face. `BatchSim` therefore splits the simulations into *layout groups*
(`layout_groups`), one `Batch` per group, as the Warp back end splits its worlds into structure
groups. With one group (every built-in object set) the arrays below are the batch's own live views;
with several, they are host arrays of all N simulations that each call scatters into the groups'
state rows before it runs and gathers back (derived fields included) after it.
"""

from __future__ import annotations

import mujoco
import mujoco.batch
import numpy as np

STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")


def data_layout(model: mujoco.MjModel) -> tuple:
    """What `mujoco.batch.Batch.set_models` needs two models to share: the shape of every array of their
    `MjData` and the size of its buffer (e.g. ``bvh_active``, one entry per bounding-volume node)."""
    data = mujoco.MjData(model)
    shapes = []
    for name in dir(data):
        if name.startswith("_"):
            continue
        try:
            value = getattr(data, name)
        except Exception:  # noqa: BLE001 - an attribute this build cannot read
            continue
        if isinstance(value, np.ndarray):
            shapes.append((name, value.shape))
    return (data.nbuffer, tuple(shapes))


def layout_groups(models: list[mujoco.MjModel]) -> list[np.ndarray]:
    """Simulation ids grouped by `data_layout` of their model, each group in ascending order, groups in
    order of their first simulation (one group when every model shares one layout)."""
    keys: dict[int, tuple] = {}
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(models):
        if id(m) not in keys:
            keys[id(m)] = data_layout(m)
        groups.setdefault(keys[id(m)], []).append(i)
    return [np.asarray(ids, dtype=np.int64) for ids in groups.values()]


class BatchSim:
    def __init__(self, models: list[mujoco.MjModel], nthread: int = 0, outputs: tuple[str, ...] = ()):
        if not models:
            raise ValueError("BatchSim needs at least one model")
        self.models = list(models)
        self.model = self.models[0]
        self.nsim = len(self.models)
        self.groups = layout_groups(self.models) if any(m is not self.model for m in self.models) \
            else [np.arange(self.nsim)]
        """Simulation ids of each layout group (one `mujoco.batch.Batch` each)."""
        self.batches = []
        for ids in self.groups:
            group_models = [self.models[i] for i in ids]
            b = mujoco.batch.Batch(group_models[0], nsim=len(ids), nthread=nthread, persistent=True)
            if any(m is not group_models[0] for m in group_models):
                b.set_models(group_models)
            self.batches.append(b)
        self._where = np.empty((self.nsim, 2), dtype=np.int64)  # sim -> (group, row in the group)
        for g, ids in enumerate(self.groups):
            self._where[ids, 0], self._where[ids, 1] = g, np.arange(len(ids))
        self._state_names = ("qpos", "qvel", "ctrl") + (("mocap_pos", "mocap_quat") if self.model.nmocap else ())
        self._output_names = ("sensordata",) + tuple(outputs)
        self.batch = self.batches[0] if len(self.batches) == 1 else None
        """The one `mujoco.batch.Batch` when every simulation shares one layout (else None: see `batches`)."""
        if self.batch is not None:  # the batch's live views: no copies
            arrays = {name: self.batch.bind(name) for name in self._state_names + self._output_names}
        else:  # host arrays of all simulations, scattered into / gathered from the groups around every call
            arrays = {name: np.zeros((self.nsim,) + self.batches[0].bind(name).shape[1:])
                      for name in self._state_names + self._output_names}
        self._arrays = arrays
        self._gather()
        self.qpos, self.qvel, self.ctrl = arrays["qpos"], arrays["qvel"], arrays["ctrl"]
        self.mocap_pos = arrays.get("mocap_pos")
        self.mocap_quat = arrays.get("mocap_quat")
        self.outputs = {name: arrays[name] for name in self._output_names}
        self.failed = np.zeros(self.nsim, dtype=bool)
        """Simulations in which MuJoCo raised during the last step (they kept their old state)."""

    # -- several layout groups: host arrays <-> the groups' rows ----------------------------------------
    def _scatter(self) -> None:
        """The host state (what the task wrote) into every group's state rows."""
        if self.batch is not None:
            return
        for ids, b in zip(self.groups, self.batches):
            for name in self._state_names:
                b.bind(name)[:] = self._arrays[name][ids]

    def _gather(self) -> None:
        """Every group's state and derived fields into the host arrays."""
        if self.batch is not None:
            return
        for ids, b in zip(self.groups, self.batches):
            for name in self._state_names + self._output_names:
                self._arrays[name][ids] = b.bind(name)

    def _local(self, ids):
        """Per group: (group index, that group's rows of the simulations `ids`), skipping groups without any;
        `ids` None: every group with None (all its rows)."""
        if self.batch is not None:
            return [(0, ids)]
        if ids is None:
            return [(g, None) for g in range(len(self.batches))]
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        where = self._where[ids]
        return [(g, where[where[:, 0] == g, 1]) for g in range(len(self.batches)) if (where[:, 0] == g).any()]

    # -- the physics interface (sim/backend.py) --------------------------------------------------------
    @property
    def nthread(self) -> int:
        return self.batches[0].nthread

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]

    def step(self, nstep: int) -> None:
        """Advance every simulation by `nstep` substeps; sensors and kinematics describe the new state."""
        self.failed[:] = False
        self._scatter()
        for ids, b in zip(self.groups, self.batches):
            try:
                b.step(nstep=nstep, stage=mujoco.mjtStage.mjSTAGE_ACC)
            except mujoco.batch.SimulationError as err:
                self.failed[ids[np.asarray(err.ids)]] = True
        self._gather()

    def forward(self, ids=None) -> None:
        self._scatter()
        for g, rows in self._local(ids):
            self.batches[g].forward(ids=rows)
        self._gather()

    def reset(self, ids) -> None:
        self._scatter()
        for g, rows in self._local(ids):
            self.batches[g].reset(ids=rows, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._gather()

    def set_models(self, models: list[mujoco.MjModel]) -> None:
        """Run simulation i on ``models[i]`` from now on (e.g. edited copies, as domain randomization makes);
        each must keep the layout of the model it replaces."""
        if len(models) != self.nsim:
            raise ValueError(f"set_models needs one model per simulation ({self.nsim}), got {len(models)}")
        self.models = list(models)
        for ids, b in zip(self.groups, self.batches):
            b.set_models([self.models[i] for i in ids])

    def warning_counts(self) -> np.ndarray:
        """(nsim,) total MuJoCo warnings raised so far per simulation."""
        if self.batch is not None:
            warning = np.asarray(self.batch.warning)
            return warning.reshape(self.nsim, -1, 2)[:, :, 1].sum(axis=1)  # mjWarningStat: (lastinfo, number)
        counts = np.zeros(self.nsim, dtype=np.int64)
        for ids, b in zip(self.groups, self.batches):
            warning = np.asarray(b.warning)
            counts[ids] = warning.reshape(len(ids), -1, 2)[:, :, 1].sum(axis=1)  # mjWarningStat: (lastinfo, number)
        return counts

    def get_state(self) -> dict[str, np.ndarray]:
        self._scatter()
        state = {}
        for name in STATE_FIELDS:
            try:
                parts = [np.array(b.bind(name)) for b in self.batches]
            except Exception:  # a field this model does not have (e.g. act)
                continue
            value = np.zeros((self.nsim,) + parts[0].shape[1:], dtype=parts[0].dtype)
            for ids, part in zip(self.groups, parts):
                value[ids] = part
            state[name] = value
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for name, value in state.items():
            if self.batch is not None:
                self.batch.bind(name)[:] = value
                continue
            value = np.asarray(value)
            for ids, b in zip(self.groups, self.batches):
                b.bind(name)[:] = value[ids]
            if name in self._state_names:
                self._arrays[name][:] = value
        self.forward()

    def get_data(self, i: int) -> mujoco.MjData:
        self._scatter()
        g, row = self._where[i]
        return self.batches[g].get_data(int(row))
