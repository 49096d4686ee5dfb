"""A retarget's options: one frozen record with the defaults and the checks, read by
:func:`mocapfit.retarget.retargeter.retarget` and the ``mocapfit retarget`` command
alike (no numpy here)."""

import numbers
from dataclasses import dataclass

from mocapfit.errors import MocapfitError
from mocapfit.records import OptionsRecord


@dataclass(frozen=True)
class RetargetOptions(OptionsRecord):
    """How :func:`mocapfit.retarget.retargeter.retarget` carries a motion onto another skeleton.

    source_rest, target_rest: ``transfer.RestPose`` (default: each skeleton's offsets);
    align_bones: transfer rotations so that bone directions, not local frames, match;
    fit_plants: enforce the source's foot plants with the multilevel fitter;
    max_levels, tolerance: passed to the fitter (tolerance in target file units);
    contact_thresholds: overrides for ``contacts.detect_contacts``;
    floor_pass: refit with extra constraints where a target foot point sinks below the
        floor more than the source's did;
    map_path: a joint-map file applied over the automatic map (when no map is given);
    hands: also constrain both hands (wrists) at every frame to the source's hand
        positions relative to the hips, scaled (for contact with props or the body; arms
        of other proportions then bend to reach);
    on_level: passed to the fitter (each level's record as it finishes).
    """

    KIND = "retarget option"

    source_rest: object = None
    target_rest: object = None
    align_bones: bool = True
    fit_plants: bool = True
    max_levels: int = 7
    tolerance: float | None = None
    contact_thresholds: dict | None = None
    floor_pass: bool = True
    map_path: object = None
    hands: bool = False
    on_level: object = None

    def __post_init__(self):
        if not (isinstance(self.max_levels, numbers.Integral) and self.max_levels >= 1):
            raise MocapfitError(f"retarget option max_levels must be a whole number >= 1, got {self.max_levels!r}")
        if self.tolerance is not None and not (isinstance(self.tolerance, numbers.Real) and self.tolerance > 0):
            raise MocapfitError(f"retarget option tolerance must be a number > 0, got {self.tolerance!r}")
