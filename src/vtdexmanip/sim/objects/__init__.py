"""Procedural object families of the tasks and their seen (training) / unseen (test) splits.

Every object of a family shares one kinematic structure and differs only in sizes and colours (unused
geoms are hidden slots, `sim.scene.hide_geom`), so all of them compile from one spec template into models
of the same layout: one `mujoco.batch.Batch` can then run a different object in every simulation.

    bottles    BottleCap: bottles with a cap on a hinge
    faucets    Faucet: taps with a lever, cross or knob handle
    levers     Lever: rail-and-slider mechanisms
    shapes     Table / in-hand reorientation: everyday objects of up to four primitives
    handover   Hand-over: small free objects in their principal frame
"""

from __future__ import annotations

from typing import Sequence, TypeVar

T = TypeVar("T")
SPLITS = ("seen", "unseen")


def split_of(seen: Sequence[T], unseen: Sequence[T], split: str) -> Sequence[T]:
    """The objects of `split`: "seen" or "unseen"; any other name raises a ValueError."""
    if split == "seen":
        return seen
    if split == "unseen":
        return unseen
    raise ValueError(f"unknown split {split!r}; use 'seen' or 'unseen'")
