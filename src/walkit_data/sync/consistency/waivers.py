"""acquisition.toml `[sync.waive]`: the lab's waivers of a check for a trial."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkit_data.config_keys import check_keys, nearest_key
from walkit_data.sync.consistency.registry import CHECK_NAMES
from walkit_data.sync.errors import SyncError


@dataclass(frozen=True)
class Waivers:
    """acquisition.toml `[sync.waive]`: trial -> check -> the lab's reason."""

    by_trial: Mapping[str, Mapping[str, str]] = field(default_factory=dict)

    @classmethod
    def from_sync_table(cls, table: Mapping[str, Any], *, path: Path | str) -> Waivers:
        """Read the `[sync]` table of acquisition.toml.

        Raises:
            SyncError: an unknown key, a check nobody runs (named with the nearest), or a reason
                that is not a non-empty string.
        """
        check_keys(table, ("waive",), "[sync]", path=path, error=SyncError)
        waive = table.get("waive", {})
        if not isinstance(waive, Mapping):
            raise SyncError("[sync.waive] must be a table of trials", path=path)
        by_trial: dict[str, dict[str, str]] = {}
        for trial, checks in waive.items():
            where = f'[sync.waive."{trial}"]'
            if not isinstance(checks, Mapping):
                raise SyncError(
                    f'{where} must be a table: check = "reason" (checks: {", ".join(CHECK_NAMES)})',
                    path=path,
                )
            check_keys(checks, CHECK_NAMES, where, path=path, error=SyncError)
            for check, reason in checks.items():
                if not isinstance(reason, str) or not reason.strip():
                    raise SyncError(
                        f"{where} {check}: the reason must be a non-empty string (it goes into "
                        "sync.json and the QC report)",
                        path=path,
                    )
            by_trial[str(trial)] = {str(k): str(v).strip() for k, v in checks.items()}
        return cls(by_trial)

    def for_trial(self, key: str, source_key: str | None = None) -> dict[str, str]:
        """The waivers of one trial, named canonically (S01/T01) or as raw/ names it."""
        out: dict[str, str] = {}
        for name in (source_key, key):
            if name is not None:
                out.update(self.by_trial.get(name, {}))
        return out

    def check_trials(self, known: Mapping[str, str], *, path: Path | str) -> None:
        """Refuse a waiver of a trial the acquisition does not hold.

        Args:
            known: every trial name (canonical and as raw/ names it) -> its canonical key.
            path: acquisition.toml, for the error.

        Raises:
            SyncError: naming the trial and the nearest trial there is.
        """
        for trial in self.by_trial:
            if trial in known:
                continue
            nearest = nearest_key(trial, known)
            hint = f"did you mean {nearest!r}?" if nearest else "name it S01/T01"
            raise SyncError(
                f"[sync.waive] names the trial {trial!r}, which the acquisition does not hold "
                f"({hint})",
                path=path,
            )
