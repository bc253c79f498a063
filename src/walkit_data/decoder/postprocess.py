"""Post-processing of online predictions: a 2 s minimum action, no TR right after TL or back."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import Action

MIN_ACTION_S: Final = 2.0
FORBIDDEN: Final[frozenset[tuple[int, int]]] = frozenset(
    {(int(Action.TR), int(Action.TL)), (int(Action.TL), int(Action.TR))}
)


class PostProcessor:
    """Streaming filter over raw class predictions (reference study, section 4.4.1).

    A transition to a new class is accepted only once the current class has lasted at least
    `min_action_s`, and never from one turn straight into the opposite turn. The first raw
    prediction starts the first action.

    Args:
        min_action_s: minimum duration of an action before another may start, in seconds.
        forbidden: (from, to) class pairs never allowed as a direct transition.
    """

    def __init__(
        self,
        min_action_s: float = MIN_ACTION_S,
        forbidden: Iterable[tuple[int, int]] = FORBIDDEN,
    ) -> None:
        if min_action_s < 0:
            raise ValueError(f"min_action_s must be >= 0, got {min_action_s}")
        self.min_action_s = float(min_action_s)
        self.forbidden = frozenset((int(a), int(b)) for a, b in forbidden)
        self.current: int | None = None
        self.since_s = 0.0

    def __repr__(self) -> str:
        return (
            f"PostProcessor(min_action_s={self.min_action_s}, forbidden={sorted(self.forbidden)})"
        )

    def reset(self) -> None:
        """Forget the current action (a new trial starts)."""
        self.current = None
        self.since_s = 0.0

    def update(self, raw: int, t_s: float) -> int:
        """Take the newest raw prediction and return the post-processed class.

        Args:
            raw: the model's class at this step.
            t_s: the time of this step in seconds (non-decreasing).

        Returns:
            The class the walker should act on now.
        """
        raw = int(raw)
        if self.current is None or (
            raw != self.current
            and t_s - self.since_s >= self.min_action_s
            and (self.current, raw) not in self.forbidden
        ):
            self.current, self.since_s = raw, float(t_s)
        return self.current


def postprocess(
    raw: npt.ArrayLike, times_s: npt.ArrayLike, min_action_s: float = MIN_ACTION_S
) -> npt.NDArray[np.int64]:
    """Apply `PostProcessor` to a whole sequence of raw predictions.

    Args:
        raw: raw class per step.
        times_s: time of each step in seconds.
        min_action_s: minimum action duration.

    Returns:
        The post-processed class per step.
    """
    filt = PostProcessor(min_action_s)
    raw_a = np.asarray(raw, dtype=np.int64)
    t = np.asarray(times_s, dtype=np.float64)
    return np.array(
        [filt.update(int(r), float(s)) for r, s in zip(raw_a, t, strict=True)], np.int64
    )
