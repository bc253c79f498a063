"""`walkit-data dataset push`: what a built dataset folder uploads, within the Hub's limits.

An image-embedded build (`build-balanced --embed-images`) uploads its shards, card and meta
files (`hub.upload_patterns`): a few dozen files. Any other build holds one PNG per image and
frame (15 281 files for the demo, half a million for a study: more than the Hub takes in a
commit or a repository), so it is pushed as the embedded build would be: its shards are built
at push time from its PNGs into a staging folder, `<dataset>/.walkit-data-push/<org>--<name>/`
(hidden: the manifest and the uploads skip it), with the card and info.json of an embedded
build. A rerun reuses the staging folder while manifest.json is unchanged.

Small uploads are one `upload_folder` commit; large ones (more than `LARGE_UPLOAD_FILES` files
or `LARGE_UPLOAD_BYTES` bytes) go through huggingface_hub's resumable large-folder upload from
the staging folder: `upload_large_folder` where the client has it (0.25 to 1.x; it keeps its
resume state in the folder it uploads, so never the dataset's own), else `upload_folder`,
which from huggingface_hub 2 commits large folders in batches and resumes by re-running (with
hf_xet, which it installs by default). `plan_push` is what `--dry-run` lists.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final

import pandas as pd

from walkit_data.atomic import link_or_copy, write_json
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.dataset.errors import DatasetError
from walkit_data.dataset.files import (
    INFO_FILE,
    MANIFEST_FILE,
    SEQUENCES_FILE,
    read_frame_tables,
    read_info,
)
from walkit_data.dataset.hub import (
    CARD_FILE,
    ConfigFiles,
    balanced_features,
    card_front_matter,
    plan_config_shards,
    plan_split_shards,
    planned_bytes,
    upload_patterns,
    write_config_shards,
    write_split_shards,
)
from walkit_data.extras import require
from walkit_data.formats.dataset import dump_info

PUSH_DIR: Final = ".walkit-data-push"
LARGE_UPLOAD_FILES: Final = 100
LARGE_UPLOAD_BYTES: Final = 2 * 1024**3
REPO_PATTERN: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")
_LINKED: Final = (SEQUENCES_FILE, "meta/counts.png")  # the dataset's own, linked into staging
_HUB_CACHE: Final = ".cache"  # upload_large_folder's resume state, inside the folder it uploads


def repo_problem(repo: str) -> str | None:
    """Why `repo` is not a hub repository id ORG/NAME (None when it is one)."""
    if not REPO_PATTERN.match(repo) or ".." in repo or repo.endswith((".git", ".")):
        return f"--repo must be ORG/NAME (letters, digits, '-', '_', '.'), got {repo!r}"
    return None


@dataclass(frozen=True)
class PushFile:
    """One file of an upload: its path in the repository and its size."""

    name: str
    bytes: int
    built: bool = False  # made at push time: `bytes` is the planned size of its content


@dataclass
class PushPlan:
    """What `dataset push` uploads from `root`, and from which folder."""

    root: Path
    files: list[PushFile]
    embedded: bool  # the build already holds the shards (no staging)
    shards: list[tuple[str, pd.DataFrame]] = field(default_factory=list, repr=False)
    configs: ConfigFiles | None = field(default=None, repr=False)
    frames: pd.DataFrame | None = field(default=None, repr=False)

    @property
    def total_bytes(self) -> int:
        return sum(item.bytes for item in self.files)

    @property
    def large(self) -> bool:
        return len(self.files) > LARGE_UPLOAD_FILES or self.total_bytes > LARGE_UPLOAD_BYTES


def _all_files(root: Path) -> list[str]:
    return sorted(
        path.relative_to(root).as_posix()
        for path in root.rglob("*")
        if path.is_file() and PUSH_DIR not in path.relative_to(root).parts
    )


def plan_push(root: Path) -> PushPlan:
    """The files a push of `root` uploads (an embedded build's, or the shards it would build).

    Raises:
        MissingExtraError: huggingface_hub is not installed.
        DatasetError: info.json, the card or a frame table is unreadable, or a PNG is missing.
    """
    hub = require("huggingface_hub", "hf", "pushing a dataset")
    info = read_info(root)
    if info.embed_images:
        allow, ignore = upload_patterns(root)
        names = hub.utils.filter_repo_objects(
            _all_files(root), allow_patterns=allow, ignore_patterns=ignore
        )
        files = [PushFile(name, (root / name).stat().st_size) for name in names]
        return PushPlan(root, files, embedded=True)
    frames = read_frame_tables(root)
    shards = plan_split_shards(root, frames, embed_images=True)
    configs = plan_config_shards(root, _card_tables(hub, root), embed_images=True)
    files = [PushFile(name, planned_bytes(root, rows), built=True) for name, rows in shards]
    files += [PushFile(shard.name, shard.planned_bytes, built=True) for shard in configs.shards]
    for name in (CARD_FILE, INFO_FILE):  # written anew: an embedded build's
        size = (root / name).stat().st_size if (root / name).is_file() else 0
        files.append(PushFile(name, size, built=True))
    files += [PushFile(name, (root / name).stat().st_size) for name in _LINKED]
    return PushPlan(
        root,
        sorted(files, key=lambda item: item.name),
        embedded=False,
        shards=shards,
        configs=configs,
        frames=frames,
    )


def _card_tables(hub: Any, root: Path) -> dict[str, dict[str, list[str]]]:
    """config -> hub split -> per-trial tables, as the card of a build without images lists."""
    header = hub.metadata_load(root / CARD_FILE) or {}
    tables: dict[str, dict[str, list[str]]] = {}
    for config in header.get("configs", []):
        name = config.get("config_name")
        if name not in ("transitions", "untrimmed"):
            continue
        for entry in config.get("data_files", []):
            paths = entry["path"]
            listed = [paths] if isinstance(paths, str) else list(paths)
            tables.setdefault(name, {})[str(entry["split"])] = listed
    return tables


def staging_folder(root: Path, repo: str, revision: str | None) -> Path:
    """`<root>/.walkit-data-push/<org>--<name>[--<revision>]`: one per destination, since
    upload_large_folder's resume state says what that destination already has."""
    slug = repo.replace("/", "--")
    if revision:
        slug += "--" + re.sub(r"[^A-Za-z0-9._-]", "_", revision)
    return Path(root) / PUSH_DIR / slug


def _manifest_digest(root: Path) -> str:
    return hashlib.sha256((root / MANIFEST_FILE).read_bytes()).hexdigest()


def stage(plan: PushPlan, staging: Path) -> None:
    """Fill `staging` with the files of `plan`: links of the dataset's own files, and (for a
    build without embedded images) the shards, card and info.json of an embedded build.

    Reused as it is while the dataset's manifest.json is unchanged.

    Raises:
        DatasetError: the disk lacks the room for the shards, or a PNG is missing.
    """
    root = plan.root
    key_file = staging.with_name(staging.name + ".json")
    wanted = {item.name for item in plan.files}
    digest = _manifest_digest(root)
    try:
        recorded = json.loads(key_file.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        recorded = None
    if (
        isinstance(recorded, dict)
        and recorded.get("manifest_sha256") == digest
        and sorted(recorded.get("files", [])) == sorted(wanted)
        and all((staging / name).is_file() for name in wanted)
    ):
        return
    key_file.unlink(missing_ok=True)  # until the staging is complete again
    staging.mkdir(parents=True, exist_ok=True)
    if not plan.embedded:
        needed = sum(item.bytes for item in plan.files if item.built)
        free = shutil.disk_usage(staging).free
        if needed > free:
            raise DatasetError(
                f"the embedded shards need about {needed / 1e9:.1f} GB and the disk has "
                f"{free / 1e9:.1f} GB free: free space, or rebuild with "
                "`walkit-data build-balanced --embed-images` and push that",
                path=root,
            )
        _build_embedded(plan, staging)
    for name in wanted:
        if (root / name).is_file() and (plan.embedded or name in _LINKED):
            link_or_copy(root / name, staging / name)
    for path in sorted(staging.rglob("*"), reverse=True):
        relative = path.relative_to(staging)
        if relative.parts[0] == _HUB_CACHE:
            continue
        if path.is_file() and relative.as_posix() not in wanted:
            path.unlink()
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    write_json(
        key_file,
        {"schema_version": SCHEMA_VERSION, "manifest_sha256": digest, "files": sorted(wanted)},
    )


def _build_embedded(plan: PushPlan, staging: Path) -> None:
    """The shards of the three configs with the PNG bytes, and the card of an embedded build."""
    from walkit_data.dataset.build import BuildSummary
    from walkit_data.dataset.card import write_card

    assert plan.configs is not None and plan.frames is not None
    root = plan.root
    write_split_shards(root, plan.shards, embed_images=True, target=staging)
    write_config_shards(root, plan.configs, target=staging)
    built = read_info(root)
    source, sequences = built.source, built.total_sequences
    if source is None or source.options is None or sequences is None:
        raise DatasetError(
            "info.json lacks source.options or total_sequences: rebuild the dataset with "
            "`walkit-data build-balanced`",
            path=root / INFO_FILE,
        )
    info = replace(
        built,
        source=replace(
            source,
            options={**source.options, "embed_images": True},
            embedded_by="walkit-data dataset push (from the PNGs of this build)",
        ),
    )
    summary = BuildSummary(
        out=root,
        sequences=sequences,
        frames=info.total_frames,
        per_class=dict(info.per_class_frames or {}),
        splits={name: split.to_json() for name, split in info.splits.items()},
        skipped=[dict(s) for s in info.skipped or ()],
        dropped_for_balance=[dict(s) for s in info.dropped_for_balance or ()],
    )
    front = card_front_matter(
        balanced_features(plan.frames, embed_images=True),
        [name for name, _ in plan.shards],
        plan.configs,
    )
    write_card(staging / CARD_FILE, info, summary, front_matter=front)
    dump_info(info, staging)


@dataclass(frozen=True)
class PushResult:
    """What `push_dataset` did: the plan, and the repository's URL (None for a dry run)."""

    plan: PushPlan
    url: str | None
    large: bool  # uploaded with upload_large_folder


def push_dataset(
    root: Path,
    repo: str,
    *,
    dry_run: bool = False,
    private: bool = False,
    token: str | None = None,
    endpoint: str | None = None,
    revision: str | None = None,
) -> PushResult:
    """Upload a built dataset folder to a hub dataset repository (created when missing).

    The folder is verified against its manifest first (no image decoding), so a changed or
    half-built folder is never published; the tool's own files stay behind.

    Args:
        root: the dataset folder.
        repo: `ORG/NAME` of the dataset repository.
        dry_run: only plan: nothing is built, nothing sent.
        private: create the repository private.
        token: the hub token (huggingface_hub's own lookup when None).
        endpoint: another hub endpoint (huggingface_hub's default when None).
        revision: the branch to upload to (the default branch when None).

    Raises:
        MissingExtraError: huggingface_hub is not installed.
        DatasetError: `repo` is not ORG/NAME, the staging cannot be built, or the upload
            failed (with the hub's reason).
        VerifyError: the folder does not match its manifest.
    """
    from walkit_data.dataset.manifest import verify_dataset

    problem = repo_problem(repo)
    if problem is not None:
        raise DatasetError(problem, path=root)
    hub = require("huggingface_hub", "hf", "pushing a dataset")
    verify_dataset(root, decode=False)
    plan = plan_push(root)
    if dry_run:
        return PushResult(plan, None, plan.large)
    api = hub.HfApi(endpoint=endpoint, token=token)
    staged = not plan.embedded or plan.large
    folder = staging_folder(root, repo, revision) if staged else Path(root)
    if staged:
        stage(plan, folder)
    try:
        url = api.create_repo(repo, repo_type="dataset", private=private, exist_ok=True)
        if plan.large and hasattr(api, "upload_large_folder"):
            api.upload_large_folder(
                repo_id=repo,
                folder_path=str(folder),
                repo_type="dataset",
                revision=revision,
                private=private,
                print_report=False,
            )
        else:
            allow = None if staged else [item.name for item in plan.files]
            api.upload_folder(  # in huggingface_hub 2: batched, resumed by a rerun
                folder_path=str(folder),
                repo_id=repo,
                repo_type="dataset",
                revision=revision,
                allow_patterns=allow,
                ignore_patterns=[f"{_HUB_CACHE}/**"],
                commit_message=f"walkit-data dataset push of {Path(root).name}/",
            )
    except Exception as exc:  # requests, hub HTTP errors and OSError: all a failed upload
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DatasetError(f"upload to {repo} failed: {reason}", path=root) from exc
    return PushResult(plan, str(url), plan.large)
