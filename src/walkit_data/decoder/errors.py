"""Errors of the decoder stage."""

from __future__ import annotations

from walkit_data.errors import WalkitError


class DecoderError(WalkitError):
    """The decoder cannot train, evaluate or decode: a dataset file, checkpoint or option is bad."""


class TorchMissingError(DecoderError):
    """PyTorch is not installed; the decoder needs the `[decoder]` extra."""

    def __init__(self) -> None:
        from walkit_data.extras import install_command

        super().__init__(
            f"the decoder needs PyTorch: install the extra with {install_command('decoder')}"
        )


def require_torch() -> None:
    """Fail with one line naming the extra when torch cannot be imported.

    Raises:
        TorchMissingError: torch is not installed.
    """
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        raise TorchMissingError() from exc
