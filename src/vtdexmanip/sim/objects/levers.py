"""Rail-and-slider mechanisms of the Lever task (seen / unseen): a fixed part welded to the table and a
slider on a prismatic joint along -y, in five archetypes that share one geom layout (unused slots are
hidden). The unseen mechanisms are the seen ones scaled by 0.9 and 1.1."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from . import split_of

KINDS = ("clamp_hanger", "deadbolt", "gas_spring", "padlock", "telescoping_slide")
UNSEEN_SCALES = (0.9, 1.1)
BASE_SLOTS = ("base_main", "base_tube", "base_foot_a", "base_foot_b")  # box, cylinder, box, box
SLIDER_SLOTS = ("slider_main", "slider_rod", "slider_stem", "slider_grip")  # box, cylinder, capsule, capsule
_ALONG_Y = [math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0]  # turns local z onto +y
_ALONG_X = [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]  # turns local z onto +x
_LENGTHS = ("axis_height", "length", "width", "slider_length", "slider_width", "stem_height", "grip_length",
            "grip_radius")


@dataclass(frozen=True)
class Mechanism:
    """One rail-and-slider mechanism (metres). The slider's handle (grip) sits above x = y = 0 at s = 0.

    The fixed part lies mostly on the +y side and the slider's body reaches into it; as s grows
    the slider comes out toward -y (a bolt leaving its housing, a rod leaving its tube ...).
    """

    name: str
    kind: str
    axis_height: float  # height of the sliding axis above the table
    length: float  # length of the fixed part along the slide
    width: float  # cross-section of the fixed part (diameter or width)
    slider_length: float  # length of the moving member along the slide
    slider_width: float  # cross-section of the moving member
    stem_height: float  # handle post above the moving member (0: the grip sits on the axis)
    grip_length: float  # length of the grip bar (along x)
    grip_radius: float
    base_rgba: tuple[float, float, float, float] = (0.6, 0.62, 0.65, 1.0)
    slider_rgba: tuple[float, float, float, float] = (0.95, 0.5, 0.1, 1.0)

    def scaled(self, factor: float) -> "Mechanism":
        return replace(self, name=f"{self.name}_s{factor:g}", **{k: getattr(self, k) * factor for k in _LENGTHS})

    def layout(self) -> dict[str, tuple | None]:
        """Slot -> (pos, size, quat) in the fixed part's frame (base slots) or the slider's frame at the
        axis point (slider slots); None hides the slot."""
        return _LAYOUTS[self.kind](self)

    @property
    def handle_offset(self) -> tuple[float, float, float]:
        """The handle point (the grip's centre) in the slider's frame."""
        return tuple(self.layout()["slider_grip"][0])

    @property
    def handle_height(self) -> float:
        """Height of the handle point above the table."""
        return self.axis_height + self.handle_offset[2]

    @property
    def top(self) -> float:
        """Highest point of the mechanism above the table (at s = 0)."""
        return layout_top(self.layout(), self.axis_height)

    def validate(self) -> "Mechanism":
        if self.kind not in KINDS:
            raise ValueError(f"mechanism {self.name!r}: kind {self.kind!r} is not one of {KINDS}")
        for key in _LENGTHS:
            value = getattr(self, key)
            low_ok = value > 0 if key in ("axis_height", "length", "width") else value >= 0
            if not (low_ok and value < 0.5):
                raise ValueError(f"mechanism {self.name!r}: {key}={value} m is outside its range")
        for slot, item in self.layout().items():
            if item is None:
                continue
            pos, size, quat = item
            z0 = self.axis_height if slot.startswith("slider") else 0.0
            if slot.startswith("slider") and z0 + pos[2] - _half_height(slot, size, quat) < 0.005:
                raise ValueError(f"mechanism {self.name!r}: {slot} would touch the table")
        return self


def layout_top(layout: dict, axis_height: float) -> float:
    out = 0.0
    for slot, item in layout.items():
        if item is not None:
            pos, size, quat = item
            z0 = axis_height if slot.startswith("slider") else 0.0
            out = max(out, z0 + pos[2] + _half_height(slot, size, quat))
    return out


def slot_volume(slot: str, size) -> float:
    if slot in ("base_tube", "slider_rod"):
        return math.pi * size[0] ** 2 * 2 * size[1]
    if slot in ("slider_stem", "slider_grip"):
        return math.pi * size[0] ** 2 * 2 * size[1] + 4.0 / 3.0 * math.pi * size[0] ** 3
    return 8.0 * size[0] * size[1] * size[2]


def _half_height(slot: str, size, quat) -> float:
    if slot in ("base_tube", "slider_rod"):
        return size[0]  # cylinders along y
    if slot == "slider_stem":
        return size[0] + size[1]  # vertical capsule
    if slot == "slider_grip":
        return size[0]  # capsule along x
    return size[2]  # boxes


# -- the five archetypes -------------------------------------------------------------------------------
def _clamp_hanger(m: Mechanism) -> dict:
    """A square bar on two posts with a clamp block sliding along it; a hanger hook stands on the block."""
    a, w = m.axis_height, m.width
    y_back = 0.05 * m.length / 0.32
    bar_center = y_back - m.length / 2
    block_h = m.slider_width / 2
    return {
        "base_main": ((0, bar_center, a), (w / 2, m.length / 2, w / 2), None),
        "base_tube": None,
        "base_foot_a": ((0, y_back - w / 2, (a - w / 2) / 2), (w * 0.6, w / 2, (a - w / 2) / 2), None),
        "base_foot_b": ((0, y_back - m.length + w / 2, (a - w / 2) / 2), (w * 0.6, w / 2, (a - w / 2) / 2), None),
        "slider_main": ((0, 0, 0), (m.slider_width / 2, m.slider_length / 2, block_h), None),
        "slider_rod": ((m.slider_width / 2 + 0.004, 0, 0), (0.004, m.slider_length / 2 * 0.8, 0), _ALONG_Y),
        "slider_stem": ((0, 0, block_h + m.stem_height / 2), (0.005, m.stem_height / 2, 0), None),
        "slider_grip": ((0, 0, block_h + m.stem_height), (m.grip_radius, m.grip_length / 2, 0), _ALONG_X),
    }


def _deadbolt(m: Mechanism) -> dict:
    """A bolt in a cylindrical housing fixed to a door-edge plate; a thumb knob rides on the bolt."""
    a, r = m.axis_height, m.width / 2
    y0 = 0.012  # the housing starts just behind the knob
    plate_h = min(a, 1.6 * r)
    return {
        "base_main": ((0, y0 + m.length + 0.004, a), (2 * r, 0.004, plate_h), None),
        "base_tube": ((0, y0 + m.length / 2, a), (r, m.length / 2, 0), _ALONG_Y),
        "base_foot_a": ((0, y0 + m.length / 2, (a - r) / 2), (0.7 * r, 0.4 * m.length, (a - r) / 2), None),
        "base_foot_b": ((0, -0.19, (a + r) / 2), (1.4 * r, 0.006, (a + r) / 2), None),  # strike plate
        "slider_rod": ((0, m.slider_length / 2 - 0.004, 0), (m.slider_width / 2, m.slider_length / 2, 0), _ALONG_Y),
        "slider_main": ((0, 0, m.slider_width / 2), (0.006, 0.006, 0.004), None),
        "slider_stem": ((0, 0, m.slider_width / 2 + m.stem_height / 2), (0.0045, m.stem_height / 2, 0), None),
        "slider_grip": ((0, 0, m.slider_width / 2 + m.stem_height), (m.grip_radius, m.grip_length / 2, 0), _ALONG_X),
    }


def _gas_spring(m: Mechanism) -> dict:
    """A pressure tube on two saddles with an end fitting; the piston rod's eye carries a pin (the grip)."""
    a, r = m.axis_height, m.width / 2
    y0 = 0.02
    eye = 0.5 * m.slider_width + 0.004
    return {
        "base_main": ((0, y0 + m.length + 0.01, a), (0.6 * r, 0.01, 0.6 * r), None),
        "base_tube": ((0, y0 + m.length / 2, a), (r, m.length / 2, 0), _ALONG_Y),
        "base_foot_a": ((0, y0 + 0.2 * m.length, (a - r) / 2), (r, 0.008, (a - r) / 2), None),
        "base_foot_b": ((0, y0 + 0.8 * m.length, (a - r) / 2), (r, 0.008, (a - r) / 2), None),
        "slider_rod": ((0, m.slider_length / 2, 0), (m.slider_width / 2, m.slider_length / 2, 0), _ALONG_Y),
        "slider_main": ((0, 0, 0), (eye, eye, eye), None),
        "slider_stem": ((0, 0, eye + m.stem_height / 2), (0.004, m.stem_height / 2, 0), None),
        "slider_grip": ((0, 0, eye + m.stem_height), (m.grip_radius, m.grip_length / 2, 0), _ALONG_X),
    }


def _padlock(m: Mechanism) -> dict:
    """A padlock lying on its side on a plinth; its U-shackle slides out of the lock body, the bow is the grip."""
    a = m.axis_height
    half_w, half_h = m.width / 2, 0.45 * m.width
    y0 = 0.015
    leg_x = 0.5 * m.grip_length
    return {
        "base_main": ((0, y0 + m.length / 2, a), (half_w, m.length / 2, half_h), None),
        "base_tube": ((0, y0 + m.length + 0.002, a), (0.3 * half_w, 0.003, 0), _ALONG_Y),  # keyway
        "base_foot_a": ((0, y0 + m.length / 2, (a - half_h) / 2), (0.8 * half_w, 0.4 * m.length, (a - half_h) / 2),
                        None),
        "base_foot_b": None,
        "slider_rod": ((leg_x, m.slider_length / 2, 0), (m.slider_width / 2, m.slider_length / 2, 0), _ALONG_Y),
        "slider_main": ((-leg_x, 0.3 * m.slider_length, 0), (m.slider_width / 2, 0.3 * m.slider_length,
                                                               m.slider_width / 2), None),
        "slider_stem": None,
        "slider_grip": ((0, 0, m.stem_height), (m.grip_radius, m.grip_length / 2, 0), _ALONG_X),
    }


def _telescoping_slide(m: Mechanism) -> dict:
    """A drawer slide lying flat: an outer channel on two brackets, the inner member rides on it and
    extends toward -y; a pull tab with a bar stands on the inner member's front end."""
    a, w = m.axis_height, m.width
    ch = 0.3 * w  # channel half-height
    y0 = 0.005
    inner_h = 0.2 * m.slider_width
    return {
        "base_main": ((0, y0 + m.length / 2, a), (w / 2, m.length / 2, ch), None),
        "base_tube": None,
        "base_foot_a": ((0, y0 + 0.1 * m.length, (a - ch) / 2), (0.4 * w, 0.01, (a - ch) / 2), None),
        "base_foot_b": ((0, y0 + 0.9 * m.length, (a - ch) / 2), (0.4 * w, 0.01, (a - ch) / 2), None),
        "slider_main": ((0, m.slider_length / 2, ch + inner_h), (m.slider_width / 2, m.slider_length / 2, inner_h),
                        None),
        "slider_rod": None,
        "slider_stem": ((0, 0.006, ch + 2 * inner_h + m.stem_height / 2), (0.005, m.stem_height / 2, 0), None),
        "slider_grip": ((0, 0.006, ch + 2 * inner_h + m.stem_height), (m.grip_radius, m.grip_length / 2, 0),
                        _ALONG_X),
    }


_LAYOUTS = {"clamp_hanger": _clamp_hanger, "deadbolt": _deadbolt, "gas_spring": _gas_spring, "padlock": _padlock,
            "telescoping_slide": _telescoping_slide}

SEEN_MECHANISMS: tuple[Mechanism, ...] = (
    Mechanism("clamp_hanger", "clamp_hanger", axis_height=0.07, length=0.32, width=0.014, slider_length=0.03,
              slider_width=0.026, stem_height=0.03, grip_length=0.03, grip_radius=0.007,
              base_rgba=(0.6, 0.62, 0.65, 1), slider_rgba=(0.95, 0.5, 0.1, 1)),
    Mechanism("deadbolt", "deadbolt", axis_height=0.05, length=0.12, width=0.03, slider_length=0.11,
              slider_width=0.02, stem_height=0.025, grip_length=0.026, grip_radius=0.008,
              base_rgba=(0.8, 0.65, 0.3, 1), slider_rgba=(0.85, 0.86, 0.9, 1)),
    Mechanism("gas_spring", "gas_spring", axis_height=0.06, length=0.16, width=0.028, slider_length=0.18,
              slider_width=0.01, stem_height=0.03, grip_length=0.022, grip_radius=0.009,
              base_rgba=(0.12, 0.22, 0.5, 1), slider_rgba=(0.88, 0.9, 0.92, 1)),
    Mechanism("padlock", "padlock", axis_height=0.06, length=0.06, width=0.05, slider_length=0.05,
              slider_width=0.008, stem_height=0.0, grip_length=0.034, grip_radius=0.006,
              base_rgba=(0.75, 0.12, 0.12, 1), slider_rgba=(0.8, 0.82, 0.85, 1)),
    Mechanism("telescoping_slide", "telescoping_slide", axis_height=0.05, length=0.30, width=0.04,
              slider_length=0.28, slider_width=0.03, stem_height=0.03, grip_length=0.035, grip_radius=0.007,
              base_rgba=(0.7, 0.72, 0.6, 1), slider_rgba=(0.3, 0.55, 0.85, 1)),
)

UNSEEN_MECHANISMS: tuple[Mechanism, ...] = tuple(m.scaled(s) for m in SEEN_MECHANISMS for s in UNSEEN_SCALES)


def mechanisms(split: str) -> tuple[Mechanism, ...]:
    """The named mechanism set of a split: "seen" (5) or "unseen" (10: each seen one scaled by 0.9 and 1.1)."""
    return split_of(SEEN_MECHANISMS, UNSEEN_MECHANISMS, split)


for _m in SEEN_MECHANISMS + UNSEEN_MECHANISMS:
    _m.validate()
