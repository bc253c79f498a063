"""Dataset stage: balanced frame dataset, untrimmed test trials, DIF/ADD inputs, masks, loaders."""

from __future__ import annotations
