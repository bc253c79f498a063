"""walkit-data: smart-walker recordings to labelled datasets for human motion decoding."""

from __future__ import annotations

__version__ = "0.1.0"
