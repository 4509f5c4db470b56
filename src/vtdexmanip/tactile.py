"""Tactile signal model: per-pad force (newtons) to the 20 binary glove bits.

Pipeline per policy step, for an (N envs, 20 pads) force array::

    force --(+ Gaussian noise, sigma in N)--> noisy force
          --(threshold, or hysteresis over time)--> bits
          --(masking)--> observation

Hysteresis is carried over time per env and pad: a bit turns on above ``high``, turns off
at or below ``low`` and otherwise keeps its previous value; `reset` clears it with the
episode. (The original applied its recursion over the env index instead of time.)

The glove's calibration between voltage U (V) and force F (N) is
``U = 0.7216 * F**0.5025 + 0.0398``; `force_to_voltage` and `voltage_to_force` apply it.

Forces may be numpy arrays or torch tensors (`vtdexmanip.xp`); results are of the same kind, on the
forces' device. The noise then comes from the model's `rng`: a `numpy.random.Generator` for numpy forces
(the draws of earlier versions, bit for bit), a `torch.Generator` on the forces' device for tensors, or for
either a callable ``rng(shape)`` returning standard normal draws of that shape in the forces' namespace.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from .xp import asarray_like, float_array, namespace

CAL_A, CAL_B, CAL_C = 0.7216, 0.5025, 0.0398
MASK_CHOICES = (None, "vis", "tac")


def force_to_voltage(force):
    """Glove voltage for a force in newtons (negative forces count as 0; NaN stays NaN)."""
    xp = namespace(force)
    f = float_array(force, xp)
    f = xp.where(f < 0.0, 0.0, f)
    return CAL_A * xp.pow(f, CAL_B) + CAL_C


def voltage_to_force(voltage):
    """Inverse calibration; voltages at or below the zero-force offset give 0 N (NaN stays NaN)."""
    xp = namespace(voltage)
    u = float_array(voltage, xp)
    f = xp.pow(xp.where(u > CAL_C, u - CAL_C, 0.0) / CAL_A, 1.0 / CAL_B)
    return xp.where(xp.isnan(u), xp.nan, f)


@dataclass
class TactileConfig:
    threshold: float = 0.01
    """A pad reads 1 when its (noisy) force exceeds this many newtons."""
    noise_std: float = 0.0
    """Gaussian noise sigma in newtons, added to the force before thresholding."""
    hysteresis: tuple[float, float] | None = None
    """(low, high) thresholds in N; replaces the single threshold when set."""
    mask: str | None = None
    """None, "vis" or "tac": which modality is zeroed at the observation."""

    def validate(self) -> "TactileConfig":
        if not np.isfinite(self.threshold) or self.threshold < 0:
            raise ValueError(f"tactile threshold must be a finite force >= 0 N, got {self.threshold}")
        if not np.isfinite(self.noise_std) or self.noise_std < 0:
            raise ValueError(f"tactile noise_std must be >= 0 N, got {self.noise_std}")
        if self.hysteresis is not None:
            low, high = self.hysteresis
            if not (0 <= low <= high):
                raise ValueError(f"hysteresis needs 0 <= low <= high, got low={low}, high={high}")
        if self.mask not in MASK_CHOICES:
            raise ValueError(f"mask must be one of {MASK_CHOICES}, got {self.mask!r}")
        return self

    @classmethod
    def from_dict(cls, data: "dict | TactileConfig | None") -> "TactileConfig":
        """From a run's ``config.json`` (a dict; older runs left ``hysteresis`` out, JSON made it a list)."""
        if isinstance(data, cls):
            return data
        data = dict(data or {})
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown tactile option(s) {unknown}; known: {[f.name for f in fields(cls)]}")
        if data.get("hysteresis") is not None:
            data["hysteresis"] = tuple(float(x) for x in data["hysteresis"])
        return cls(**data)

    def to_dict(self) -> dict:
        return asdict(self)

    # read-only mapping access (``dict(cfg)``, ``cfg["mask"]``, ``cfg.get("hysteresis")``) for code written
    # when a run's tactile options were a plain dict
    def keys(self) -> list[str]:
        return [f.name for f in fields(self)]

    def __getitem__(self, key: str):
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default=None):
        return getattr(self, key) if key in self.keys() else default


class TactileModel:
    """Stateful force-to-bits converter for a batch of envs.

    The hysteresis `state` (bool, (num_envs, num_pads)) lives with the forces: it starts as a numpy array
    and moves (a copy, once) to the namespace and device of forces of another kind (`asarray_like`).
    """

    def __init__(self, num_envs: int, num_pads: int = 20, config: TactileConfig | None = None,
                 rng=None):
        self.config = (config or TactileConfig()).validate()
        self.num_envs, self.num_pads = num_envs, num_pads
        self.rng = rng if rng is not None else np.random.default_rng(0)
        """numpy.random.Generator, torch.Generator or callable ``rng(shape)`` (see the module docstring)."""
        self.state = np.zeros((num_envs, num_pads), dtype=bool)

    def reset(self, ids=None) -> None:
        if ids is None:
            self.state[:] = False
        else:
            self.state[ids] = False

    def noisy(self, force):
        std = self.config.noise_std
        if std > 0:
            rng = self.rng
            if isinstance(rng, np.random.Generator):
                if namespace(force) is not np:
                    raise TypeError("tactile noise for torch forces needs a torch.Generator on their device "
                                    "or a callable rng(shape); a numpy Generator would draw on the host")
                return force + rng.normal(0.0, std, size=force.shape)
            if callable(rng):
                return force + std * rng(tuple(force.shape))
            import torch  # any other rng is a torch.Generator, and then torch is installed

            if not isinstance(rng, torch.Generator) or not isinstance(force, torch.Tensor):
                raise TypeError(f"tactile rng {type(rng).__name__} does not draw for {type(force).__name__} forces")
            return force + std * torch.randn(force.shape, generator=rng, dtype=force.dtype, device=force.device)
        return force

    def bits(self, force, ids=None):
        """Binary readings (float32, 0/1) for `force` of shape (num_envs, num_pads).

        With `ids`, `force` holds only those envs' rows and only their state advances.
        """
        xp = namespace(force)
        force = float_array(force, xp)
        if not isinstance(self.state, type(force)) or self.state.device != force.device:
            self.state = asarray_like(self.state, force)  # once, when the forces change kind or device
        sel = slice(None) if ids is None else asarray_like(ids, force)
        rows = self.num_envs if ids is None else len(sel)
        if tuple(force.shape) != (rows, self.num_pads):
            raise ValueError(f"force must have shape {(rows, self.num_pads)}, got {tuple(force.shape)}")
        f = self.noisy(force)
        if self.config.hysteresis is None:
            on = f > self.config.threshold
        else:
            low, high = self.config.hysteresis
            on = (f > high) | ((f > low) & self.state[sel])
            self.state[sel] = on
        out = xp.astype(on, xp.float32)
        if self.config.mask == "tac":
            out[:] = 0.0
        return out
