"""The one colour palette of walkit-data: the QC report's plots, the review page and exports.

Colours are hex strings (#rrggbb) so that matplotlib, the review page (sent in /api/trial's
`palette`) and any export take them as they are. The class colours are the QC report's since its
first version (seaborn's "deep" palette), so report figures did not change when the review page
adopted them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

from walkit_data.contracts import CLASS_NAMES, NO_LABEL, Action


@dataclass(frozen=True)
class Colour:
    """A colour and the word a caption uses for it."""

    hex: str
    name: str


CLASS_COLOURS: Final[dict[int, Colour]] = {
    NO_LABEL: Colour("#d0d0d0", "grey"),
    Action.STOP: Colour("#4c72b0", "blue"),
    Action.WALK: Colour("#55a868", "green"),
    Action.TR: Colour("#dd8452", "orange"),
    Action.TL: Colour("#c44e52", "red"),
}
UNKNOWN_CLASS: Final = Colour("#999999", "grey")  # an id outside the classes (never expected)
BAND: Final = Colour("#999999", "grey")  # a transition's 95 % interval
CONTACT: Final = Colour("#333333", "black")  # a foot on the ground
DROPOUT: Final = Colour("#ff4d4d", "red")  # Xsens contacts missing
# Traces: the reference (solid) and the odometry (dashed) of each speed, the pelvis yaw rate.
TRACES: Final[dict[str, Colour]] = {
    "v": Colour("#4c72b0", "blue"),
    "w": Colour("#dd8452", "orange"),
    "yaw_rate": Colour("#8172b2", "purple"),
}


def class_hex(label: int) -> str:
    """The colour of a class id (NO_LABEL included)."""
    return CLASS_COLOURS.get(label, UNKNOWN_CLASS).hex


def class_caption() -> str:
    """The class colours in words, as figure captions give them ("STOP blue, ..., grey = no
    label")."""
    named = ", ".join(f"{name} {CLASS_COLOURS[Action[name]].name}" for name in CLASS_NAMES)
    return f"{named}, {CLASS_COLOURS[NO_LABEL].name} = no label"


def palette_json() -> dict[str, Any]:
    """The palette for the review page: class colours by id (string keys, -1 = no label)."""
    return {
        "classes": {str(int(label)): colour.hex for label, colour in CLASS_COLOURS.items()},
        "band": BAND.hex,
        "contact": CONTACT.hex,
        "dropout": DROPOUT.hex,
        "traces": {name: colour.hex for name, colour in TRACES.items()},
    }
