"""The bottles of the BottleCap task (seen / unseen): a body welded to the table and a cap on a hinge."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from . import split_of


@dataclass(frozen=True)
class Bottle:
    """A bottle welded to the table with a cap on a hinge about its axis (metres, kg)."""

    name: str
    body_radius: float
    body_height: float
    shoulder_height: float  # the tapering part between body and neck
    neck_radius: float
    neck_height: float
    cap_radius: float
    cap_height: float
    cap_mass: float = 0.02
    body_rgba: tuple[float, float, float, float] = (0.6, 0.2, 0.2, 1.0)
    cap_rgba: tuple[float, float, float, float] = (0.3, 0.6, 0.6, 1.0)

    @property
    def cap_base(self) -> float:
        """Height of the cap's lower face above the table."""
        return self.body_height + self.shoulder_height + self.neck_height

    @property
    def cap_center(self) -> float:
        return self.cap_base + 0.5 * self.cap_height

    @property
    def cap_top(self) -> float:
        return self.cap_base + self.cap_height

    def validate(self) -> "Bottle":
        for key, value in asdict(self).items():
            if key.endswith("rgba") or key == "name":
                continue
            if not (0 < value < 0.5):
                raise ValueError(f"bottle {self.name!r}: {key}={value} m is outside (0, 0.5)")
        if not (self.neck_radius <= self.body_radius and self.cap_radius <= self.body_radius + 1e-9):
            raise ValueError(f"bottle {self.name!r}: neck and cap must not be wider than the body")
        if self.cap_radius < self.neck_radius:
            raise ValueError(f"bottle {self.name!r}: the cap must cover the neck")
        return self


def _b(name, body_r, body_h, shoulder_h, neck_r, neck_h, cap_r, cap_h, body_rgba, cap_rgba, mass=0.02):
    return Bottle(name, body_r, body_h, shoulder_h, neck_r, neck_h, cap_r, cap_h, mass, body_rgba, cap_rgba)


# Sizes of everyday bottles: 330 ml - 1.5 l bodies, 24-48 mm caps.
SEEN_BOTTLES: tuple[Bottle, ...] = (
    _b("water_500ml", 0.032, 0.110, 0.030, 0.014, 0.012, 0.016, 0.014, (0.55, 0.75, 0.9, 1), (0.1, 0.3, 0.8, 1)),
    _b("soda_330ml", 0.030, 0.090, 0.025, 0.013, 0.010, 0.015, 0.013, (0.8, 0.15, 0.15, 1), (0.95, 0.95, 0.95, 1)),
    _b("juice_1l", 0.040, 0.120, 0.030, 0.018, 0.012, 0.020, 0.016, (0.95, 0.6, 0.1, 1), (0.2, 0.6, 0.2, 1)),
    _b("milk_jug", 0.045, 0.100, 0.035, 0.016, 0.014, 0.019, 0.018, (0.95, 0.95, 0.9, 1), (0.1, 0.4, 0.9, 1)),
    _b("sports_drink", 0.034, 0.100, 0.020, 0.017, 0.010, 0.019, 0.020, (0.2, 0.8, 0.9, 1), (0.9, 0.9, 0.1, 1)),
    _b("ketchup", 0.033, 0.080, 0.030, 0.012, 0.008, 0.016, 0.018, (0.75, 0.05, 0.05, 1), (0.95, 0.95, 0.95, 1)),
    _b("shampoo", 0.030, 0.120, 0.015, 0.012, 0.012, 0.014, 0.022, (0.6, 0.3, 0.7, 1), (0.95, 0.85, 0.95, 1)),
    _b("vitamin_jar", 0.030, 0.060, 0.008, 0.024, 0.006, 0.026, 0.016, (0.95, 0.9, 0.8, 1), (0.8, 0.2, 0.1, 1)),
    _b("wine_mini", 0.028, 0.085, 0.035, 0.011, 0.025, 0.013, 0.015, (0.2, 0.35, 0.2, 1), (0.8, 0.7, 0.2, 1)),
    _b("peanut_jar", 0.040, 0.070, 0.010, 0.033, 0.006, 0.035, 0.014, (0.8, 0.55, 0.3, 1), (0.15, 0.15, 0.5, 1)),
)

UNSEEN_BOTTLES: tuple[Bottle, ...] = (
    _b("olive_oil", 0.031, 0.130, 0.030, 0.012, 0.014, 0.015, 0.017, (0.55, 0.6, 0.15, 1), (0.1, 0.1, 0.1, 1)),
    _b("yogurt_drink", 0.036, 0.085, 0.020, 0.019, 0.010, 0.021, 0.015, (0.95, 0.8, 0.85, 1), (0.9, 0.2, 0.4, 1)),
    _b("pill_bottle", 0.024, 0.065, 0.006, 0.020, 0.006, 0.022, 0.018, (0.9, 0.55, 0.1, 1), (0.95, 0.95, 0.95, 1)),
    _b("large_water", 0.045, 0.140, 0.040, 0.015, 0.012, 0.017, 0.016, (0.6, 0.8, 0.95, 1), (0.9, 0.1, 0.1, 1)),
    _b("honey_jar", 0.038, 0.075, 0.012, 0.028, 0.006, 0.030, 0.020, (0.85, 0.6, 0.1, 1), (0.9, 0.85, 0.2, 1)),
)


def bottles(split: str) -> tuple[Bottle, ...]:
    """The named bottle set of a split: "seen" or "unseen"."""
    return split_of(SEEN_BOTTLES, UNSEEN_BOTTLES, split)


for _bottle in SEEN_BOTTLES + UNSEEN_BOTTLES:
    _bottle.validate()
