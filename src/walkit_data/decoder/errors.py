"""Errors of the decoder stage."""

from __future__ import annotations

from walkit_data.errors import WalkitError
from walkit_data.extras import require


class DecoderError(WalkitError):
    """The decoder cannot train, evaluate or decode: a dataset file, checkpoint or option is bad."""


def require_torch() -> None:
    """Fail with one line naming the extra when torch cannot be imported.

    Raises:
        MissingExtraError: torch is not installed (the `[decoder]` extra).
    """
    require("torch", "decoder", "the decoder", shown="PyTorch")
