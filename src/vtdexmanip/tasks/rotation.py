"""What the tasks that turn one joint share (BottleCap's cap, Faucet's handle): success once the angle is
past ``config.success_angle``, the end of the episode past ``config.terminate_angle``, the angle as the
progress whose per-episode maximum is logged, and the turning state that heads their privileged
observation."""

from __future__ import annotations

import numpy as np

from ..xp import namespace
from .contract import Task


class RotationTask(Task):
    """A task whose goal is a joint turned far enough; subclasses give `angle` (and use `turning_state`)."""

    def angle(self, env) -> np.ndarray:  # pragma: no cover - abstract
        """(N,) the turning angle of the joint, rad."""
        raise NotImplementedError

    def success(self, env) -> np.ndarray:
        return self.angle(env) > self.config.success_angle

    def terminated(self, env) -> np.ndarray:
        return self.angle(env) > self.config.terminate_angle

    def progress(self, env) -> np.ndarray:
        theta = self.angle(env)
        return namespace(theta).asarray(theta, copy=True)


def turning_state(theta, dtheta, pads_on_part) -> list:
    """The privileged columns of a turning joint: angle, 0.2 x velocity, sin, cos, and whether any pad touches
    the part (`pads_on_part`: (N, 20) bool); float64 on numpy, the state's dtype on tensors."""
    xp = namespace(theta)
    touching = xp.any(pads_on_part, axis=1, keepdims=True)
    return [theta[:, None], 0.2 * dtheta[:, None], xp.sin(theta)[:, None], xp.cos(theta)[:, None],
            xp.astype(touching, theta.dtype if xp is not np else np.float64)]
