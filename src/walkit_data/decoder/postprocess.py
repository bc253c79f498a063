"""Post-processing of online predictions: a 2 s minimum action, no TR right after TL or back.

STOP may end an action before its minimum duration (`interrupting`): a walker that holds a
WALK or a turn for up to 2 s after the person has stopped pulls away from them. The study's
filter (section 4.4.1) has no such exception: `interrupting=()` restores it.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

import numpy as np
import numpy.typing as npt

from walkit_data.contracts import Action

MIN_ACTION_S: Final = 2.0
# A new class may be asked to be the raw prediction this many steps in a row before it is
# accepted. 1 (the study's filter) accepts a lone raw flip, which then holds for the minimum
# action; more steps filter flips but delay every transition by a step each. With STOP allowed
# to interrupt, 1 was best on the validation trials (bench/postprocess.py: no 1 m/s transition
# late, highest IP), so it is the default.
CONFIRM_STEPS: Final = 1
FORBIDDEN: Final[frozenset[tuple[int, int]]] = frozenset(
    {(int(Action.TR), int(Action.TL)), (int(Action.TL), int(Action.TR))}
)
INTERRUPTING: Final[frozenset[int]] = frozenset({int(Action.STOP)})


class PostProcessor:
    """Streaming filter over raw class predictions (reference study, section 4.4.1).

    A transition to a new class is accepted only once the current class has lasted at least
    `min_action_s` (unless the new class is an interrupting one), the new class has been the raw
    prediction for the last `confirm_steps` steps, and never from one turn straight into the
    opposite turn. The first raw prediction starts the first action. `confirm_steps=1` with
    `interrupting=()` is the reference study's filter.

    Args:
        min_action_s: minimum duration of an action before another may start, in seconds.
        forbidden: (from, to) class pairs never allowed as a direct transition.
        confirm_steps: consecutive raw predictions of a new class needed to accept it.
        interrupting: classes that may start before the current action's minimum duration.
    """

    def __init__(
        self,
        min_action_s: float = MIN_ACTION_S,
        forbidden: Iterable[tuple[int, int]] = FORBIDDEN,
        confirm_steps: int = CONFIRM_STEPS,
        interrupting: Iterable[int] = INTERRUPTING,
    ) -> None:
        if min_action_s < 0:
            raise ValueError(f"min_action_s must be >= 0, got {min_action_s}")
        if confirm_steps < 1:
            raise ValueError(f"confirm_steps must be >= 1, got {confirm_steps}")
        self.min_action_s = float(min_action_s)
        self.forbidden = frozenset((int(a), int(b)) for a, b in forbidden)
        self.confirm_steps = int(confirm_steps)
        self.interrupting = frozenset(int(c) for c in interrupting)
        self.current: int | None = None
        self.since_s = 0.0
        self._streak_class: int | None = None
        self._streak = 0

    def __repr__(self) -> str:
        return (
            f"PostProcessor(min_action_s={self.min_action_s}, confirm_steps={self.confirm_steps}, "
            f"forbidden={sorted(self.forbidden)}, interrupting={sorted(self.interrupting)})"
        )

    def reset(self) -> None:
        """Forget the current action (a new trial starts)."""
        self.current = None
        self.since_s = 0.0
        self._streak_class = None
        self._streak = 0

    def update(self, raw: int, t_s: float) -> int:
        """Take the newest raw prediction and return the post-processed class.

        Args:
            raw: the model's class at this step.
            t_s: the time of this step in seconds (non-decreasing).

        Returns:
            The class the walker should act on now.
        """
        raw = int(raw)
        if raw == self._streak_class:
            self._streak += 1
        else:
            self._streak_class, self._streak = raw, 1
        if self.current is None or (
            raw != self.current
            and self._streak >= self.confirm_steps
            and (t_s - self.since_s >= self.min_action_s or raw in self.interrupting)
            and (self.current, raw) not in self.forbidden
        ):
            self.current, self.since_s = raw, float(t_s)
        return self.current


def postprocess(
    raw: npt.ArrayLike,
    times_s: npt.ArrayLike,
    min_action_s: float = MIN_ACTION_S,
    confirm_steps: int = CONFIRM_STEPS,
    interrupting: Iterable[int] = INTERRUPTING,
) -> npt.NDArray[np.int64]:
    """Apply `PostProcessor` to a whole sequence of raw predictions.

    Args:
        raw: raw class per step.
        times_s: time of each step in seconds.
        min_action_s: minimum action duration.
        confirm_steps: consecutive raw predictions needed to accept a new class.
        interrupting: classes that may cut the minimum action short.

    Returns:
        The post-processed class per step.
    """
    filt = PostProcessor(min_action_s, confirm_steps=confirm_steps, interrupting=interrupting)
    raw_a = np.asarray(raw, dtype=np.int64)
    t = np.asarray(times_s, dtype=np.float64)
    return np.array(
        [filt.update(int(r), float(s)) for r, s in zip(raw_a, t, strict=True)], np.int64
    )
