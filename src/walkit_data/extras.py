"""Optional dependencies: import one, or fail with one line naming the extra that installs it."""

from __future__ import annotations

import importlib
from types import ModuleType

from walkit_data.errors import WalkitError


class MissingExtraError(WalkitError):
    """An optional package is not installed; the message names the extra to install."""


def require(module: str, extra: str, purpose: str) -> ModuleType:
    """Import `module`, or raise naming `pip install 'walkit-data[extra]'`.

    Args:
        module: the import name (e.g. "huggingface_hub").
        extra: the walkit-data extra that installs it (e.g. "hf").
        purpose: what needs it, for the message (e.g. "pushing a dataset").

    Raises:
        MissingExtraError: the module cannot be imported.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{purpose} needs {module}: install the extra with pip install 'walkit-data[{extra}]'"
        ) from exc
