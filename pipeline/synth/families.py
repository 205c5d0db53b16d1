"""Scene families: documented, seedable profiles of the world `advo synth` builds around a drive.

A `Family` says what lines the road and in which real-world ranges its sizes, spacings, cameras
and camera responses are drawn; every draw is seeded from ``(seed, seq)``, so a family and a seed
give one world. `FAMILIES` holds them by name:

- ``streets`` (the default): drawn town streets (or ``streets: narrow`` old-town streets) with
  2-7 storey blocks, parked cars, street trees and lights; KITTI's camera (1.65 m, level, KITTI's
  focal length) and the renderer's plain response.
- ``suburban``: two-lane residential streets, houses of 1-2 floors set back 6-15 m behind lawns,
  hedges along the plots, street and garden trees, few parked cars.
- ``open-road``: country roads with a shoulder and no sidewalk; fields, tree lines and woods 10-80 m
  out, guard rails, embankments, a farmhouse now and then.
- ``city``: wide streets of tall facades (5-12 floors, more behind), shop fronts on the ground floors,
  parking lanes full of cars.

Every family but ``streets`` draws a camera per drive (`advo.pipeline.synth.camera`: height
1.4-1.9 m, a small pitch, focal length as a share of the image width) and a camera response
(`advo.pipeline.synth.appearance`: exposure, gamma, white balance, vignetting, noise, blur), and
picks its textures among several generators per material (`advo.pipeline.synth.materials`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from advo.pipeline.synth.appearance import AppearanceSpec
from advo.pipeline.synth.buildings import LotStyle
from advo.pipeline.synth.camera import CameraSpec
from advo.pipeline.synth.street import StreetSpec


@dataclass(frozen=True)
class Family:
    """One scene family. ``street``/``lots``: ranges of the cross-section and the buildings;
    ``car_occupancy``: share of a parking lane filled (drawn per side); ``tree_p``, ``tree_spacing``:
    chance of street trees on a side and their spacing (m); ``pole_spacing`` (m); ``van_share``: share
    of parked cars that are vans or SUVs; ``hedge_share``,
    ``shop_share``: share of lots with a hedge / a shop front; ``rail_share``, ``bank_share``: share
    of the drive with guard rails / embankments per side; ``woods``: chances (tree line, wood) of a
    stretch; ``garden_trees``: spacing range (m) of trees on lawns, or None; ``reach``: metres beyond
    the sidewalk that its furthest object can stand; ``camera``/``appearance``: ranges, or None for
    KITTI's camera and the plain response; ``materials``: material -> generator names to pick from."""

    name: str
    street: StreetSpec | None = None  # None: the drawn (or narrow) streets of `street.draw_street`
    lots: LotStyle = LotStyle()
    car_occupancy: tuple[float, float] = (0.3, 0.85)
    tree_p: float = 0.75
    tree_spacing: tuple[float, float] = (7, 15)
    pole_spacing: tuple[float, float] = (25, 40)
    hedge_share: float = 0.0
    van_share: float = 0.0
    shop_share: float = 0.0
    rail_share: float = 0.0
    bank_share: float = 0.0
    woods: tuple[float, float] = (0.0, 0.0)
    garden_trees: tuple[float, float] | None = None
    reach: float = 0.0
    camera: CameraSpec | None = None
    appearance: AppearanceSpec | None = None
    materials: dict = field(default_factory=dict)

    @property
    def extras(self) -> bool:
        """Whether the family draws anything beyond the streets' lots, cars, trees and poles."""
        return bool(self.hedge_share or self.van_share or self.shop_share or self.rail_share or self.bank_share
                    or any(self.woods) or self.garden_trees)


STREETS = Family("streets")

SUBURBAN = Family(
    "suburban",
    street=StreetSpec(lane_w=(2.9, 3.4), n_left=((1,), (1.0,)), n_right=((0,), (1.0,)), park_left=0.3, park_right=0.5,
                      walk=(1.5, 2.5), curb_h=(0.08, 0.15)),
    lots=LotStyle(density=(0.5, 0.75), width=(10, 18), gap=(4, 10), setback=(6.0, 15.0), depth=(8, 13),
                  floors=(1, 3), back_p=0.15, back_gap=(4, 12), back_depth=(6, 10), back_floors=(1, 3)),
    car_occupancy=(0.05, 0.35), tree_p=0.8, tree_spacing=(9, 20), pole_spacing=(30, 45),
    hedge_share=0.6, van_share=0.2, garden_trees=(8.0, 25.0), reach=20.0,
    camera=CameraSpec(), appearance=AppearanceSpec(),
    materials={"ground": ("lawn", "ground"), "asphalt": ("asphalt", "worn_asphalt"), "sidewalk": ("sidewalk", "pavers"),
               "facade": ("house",)},
)

OPEN_ROAD = Family(
    "open-road",
    street=StreetSpec(lane_w=(3.2, 3.75), n_left=((1, 2), (0.8, 0.2)), n_right=((0,), (1.0,)), park_left=0.0,
                      park_right=0.0, walk=(0.6, 1.5), curb_h=(0.02, 0.05)),
    lots=LotStyle(density=(0.03, 0.12), width=(10, 25), gap=(30, 90), setback=(8.0, 30.0), depth=(8, 14),
                  floors=(1, 3), back_p=0.3, back_gap=(3, 10), back_depth=(8, 15), back_floors=(1, 2)),
    tree_p=0.0, pole_spacing=(45, 70), rail_share=0.35, bank_share=0.3, woods=(0.3, 0.3), reach=90.0,
    camera=CameraSpec(), appearance=AppearanceSpec(),
    materials={"ground": ("field", "meadow", "ground"), "asphalt": ("asphalt", "worn_asphalt"), "sidewalk": ("gravel",),
               "facade": ("house", "facade")},
)

CITY = Family(
    "city",
    street=StreetSpec(lane_w=(3.0, 3.5), n_left=((1, 2, 3), (0.4, 0.4, 0.2)), n_right=((0, 1), (0.5, 0.5)),
                      park_left=0.85, park_right=0.95, walk=(3.0, 6.0), curb_h=(0.12, 0.16)),
    lots=LotStyle(density=(0.92, 1.0), width=(10, 30), gap=(1, 4), setback=(0.0, 0.5), depth=(12, 20),
                  floors=(5, 13), back_p=0.8, back_gap=(2, 8), back_depth=(12, 24), back_floors=(6, 17)),
    car_occupancy=(0.75, 0.95), tree_p=0.3, tree_spacing=(10, 20), pole_spacing=(20, 30), shop_share=0.7,
    van_share=0.15,
    camera=CameraSpec(), appearance=AppearanceSpec(),
    materials={"asphalt": ("asphalt", "worn_asphalt"), "sidewalk": ("sidewalk", "pavers")},
)

FAMILIES = {f.name: f for f in (STREETS, SUBURBAN, OPEN_ROAD, CITY)}


def family(name: str) -> Family:
    """The family called ``name``; ValueError naming the known ones otherwise."""
    if name not in FAMILIES:
        raise ValueError(f"unknown scene family {name!r}: expected one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def family_key(name: str) -> int:
    """A family's number in `FAMILIES` (part of the seeds of its draws, so families draw apart)."""
    return list(FAMILIES).index(name)
