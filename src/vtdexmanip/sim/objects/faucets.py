"""Procedural faucets for the Faucet Screwing task, built from MuJoCo primitives.

A faucet is a tap body welded to the table (base plate, column, bonnet, spout, outlet) and a
handle on a vertical hinge at the top of the column. Handles come in three shapes that share
one geom layout (a hub, four arm slots and a marker stripe):

    lever  one long arm; the other three slots are hidden
    cross  four thin spokes, 90 degrees apart
    knob   a wide hub with four short lobes

Hidden slots get a tiny size, no mass, no collisions and an invisible colour, so every faucet
compiles to a model of the same layout and one `mujoco.batch.Batch` can run a different
faucet in every simulation. The unseen faucets are the seen ones scaled by 0.9 and 1.1.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from . import split_of

HANDLE_TYPES = ("lever", "cross", "knob")
NUM_ARMS = 4
UNSEEN_SCALES = (0.9, 1.1)

# fields that are lengths (scaled by `Faucet.scaled`); angles, masses and colours are not
_LENGTHS = ("base_radius", "base_height", "column_radius", "column_height", "spout_height", "spout_length",
            "spout_radius", "outlet_length", "hub_radius", "hub_height", "arm_length", "arm_radius")


@dataclass(frozen=True)
class Faucet:
    """One faucet (metres, radians, kg). Heights are measured from the table top."""

    name: str
    handle: str  # "lever", "cross" or "knob"
    base_radius: float
    base_height: float
    column_radius: float
    column_height: float  # table top to the hinge (top of the bonnet)
    spout_angle: float  # direction of the spout in the table plane, from +x toward +y
    spout_height: float  # height of the spout's axis
    spout_length: float  # from the column axis to the outlet
    spout_radius: float
    outlet_length: float  # the downward aerator at the spout's end
    hub_radius: float
    hub_height: float
    arm_length: float  # from the hinge axis to the end of an arm
    arm_radius: float
    arm_phase: float  # direction of arm 0 at angle 0, from +x toward +y
    handle_mass: float = 0.15
    body_rgba: tuple[float, float, float, float] = (0.75, 0.77, 0.8, 1.0)
    handle_rgba: tuple[float, float, float, float] = (0.2, 0.45, 0.85, 1.0)

    # -- derived geometry ------------------------------------------------------------------------
    @property
    def num_arms(self) -> int:
        return 1 if self.handle == "lever" else NUM_ARMS

    @property
    def arm_z(self) -> float:
        """Height of the arms' axis above the hinge: flush with the hub's top, or mid-hub for a knob."""
        if self.handle == "knob":
            return 0.5 * self.hub_height
        return self.hub_height - self.arm_radius

    @property
    def grip_height(self) -> float:
        """Height above the table of the handle's grip (the arms' axis): the tip-height target."""
        return self.column_height + self.arm_z

    @property
    def handle_top(self) -> float:
        return self.column_height + max(self.hub_height, self.arm_z + self.arm_radius)

    def scaled(self, factor: float) -> "Faucet":
        values = {k: getattr(self, k) * factor for k in _LENGTHS}
        return replace(self, name=f"{self.name}_s{factor:g}", **values)

    def validate(self) -> "Faucet":
        if self.handle not in HANDLE_TYPES:
            raise ValueError(f"faucet {self.name!r}: handle {self.handle!r} is not one of {HANDLE_TYPES}")
        for key, value in asdict(self).items():
            if key in _LENGTHS and not (0 < value < 0.5):
                raise ValueError(f"faucet {self.name!r}: {key}={value} m is outside (0, 0.5)")
        if not 0 < self.handle_mass < 5:
            raise ValueError(f"faucet {self.name!r}: handle_mass={self.handle_mass} kg is outside (0, 5)")
        if self.arm_length <= self.hub_radius + self.arm_radius:
            raise ValueError(f"faucet {self.name!r}: the arms must reach beyond the hub")
        if self.arm_radius * 2 > self.hub_height + 1e-9:
            raise ValueError(f"faucet {self.name!r}: an arm is thicker than the hub is tall")
        if self.spout_height + self.spout_radius > self.column_height - 0.01:
            raise ValueError(f"faucet {self.name!r}: the spout must leave the column below the handle")
        if self.spout_height - self.outlet_length - self.spout_radius < self.base_height:
            raise ValueError(f"faucet {self.name!r}: the outlet would reach into the base plate")
        if self.column_radius > self.base_radius or self.column_radius < self.spout_radius:
            raise ValueError(f"faucet {self.name!r}: column must be narrower than the base, wider than the spout")
        return self


_D = math.pi / 180.0

SEEN_FAUCETS: tuple[Faucet, ...] = (
    Faucet("kitchen_lever", "lever", base_radius=0.035, base_height=0.010, column_radius=0.022, column_height=0.16,
           spout_angle=-90 * _D, spout_height=0.11, spout_length=0.12, spout_radius=0.011, outlet_length=0.03,
           hub_radius=0.020, hub_height=0.022, arm_length=0.075, arm_radius=0.007, arm_phase=90 * _D,
           body_rgba=(0.78, 0.8, 0.83, 1), handle_rgba=(0.15, 0.4, 0.85, 1)),
    Faucet("bathroom_cross", "cross", base_radius=0.030, base_height=0.010, column_radius=0.018, column_height=0.12,
           spout_angle=-60 * _D, spout_height=0.07, spout_length=0.09, spout_radius=0.009, outlet_length=0.02,
           hub_radius=0.014, hub_height=0.025, arm_length=0.045, arm_radius=0.006, arm_phase=45 * _D,
           body_rgba=(0.9, 0.9, 0.92, 1), handle_rgba=(0.85, 0.15, 0.15, 1)),
    Faucet("garden_knob", "knob", base_radius=0.040, base_height=0.012, column_radius=0.025, column_height=0.12,
           spout_angle=-120 * _D, spout_height=0.07, spout_length=0.08, spout_radius=0.012, outlet_length=0.02,
           hub_radius=0.030, hub_height=0.030, arm_length=0.040, arm_radius=0.008, arm_phase=0.0,
           body_rgba=(0.55, 0.6, 0.35, 1), handle_rgba=(0.95, 0.75, 0.1, 1)),
    Faucet("basin_lever", "lever", base_radius=0.030, base_height=0.008, column_radius=0.020, column_height=0.13,
           spout_angle=-75 * _D, spout_height=0.08, spout_length=0.085, spout_radius=0.010, outlet_length=0.015,
           hub_radius=0.018, hub_height=0.026, arm_length=0.065, arm_radius=0.007, arm_phase=30 * _D,
           body_rgba=(0.25, 0.25, 0.28, 1), handle_rgba=(0.1, 0.75, 0.55, 1)),
    Faucet("vintage_cross", "cross", base_radius=0.036, base_height=0.012, column_radius=0.024, column_height=0.14,
           spout_angle=-100 * _D, spout_height=0.09, spout_length=0.11, spout_radius=0.012, outlet_length=0.025,
           hub_radius=0.016, hub_height=0.030, arm_length=0.050, arm_radius=0.0075, arm_phase=0.0,
           body_rgba=(0.8, 0.62, 0.3, 1), handle_rgba=(0.95, 0.95, 0.9, 1)),
)

UNSEEN_FAUCETS: tuple[Faucet, ...] = tuple(f.scaled(s) for f in SEEN_FAUCETS for s in UNSEEN_SCALES)


def faucets(split: str) -> tuple[Faucet, ...]:
    """The named faucet set of a split: "seen" (5) or "unseen" (10: each seen one scaled by 0.9 and 1.1)."""
    return split_of(SEEN_FAUCETS, UNSEEN_FAUCETS, split)


for _faucet in SEEN_FAUCETS + UNSEEN_FAUCETS:
    _faucet.validate()
