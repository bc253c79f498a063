"""The dataset card (dataset/README.md) and its counts plot."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from walkit_data.atomic import write_bytes, write_text
from walkit_data.contracts import CLASS_NAMES
from walkit_data.dataset.errors import DatasetError
from walkit_data.formats.dataset import INFO_FILE, DatasetInfo, DatasetSource
from walkit_data.formats.json_fields import JsonObject, JsonValue

T = TypeVar("T")

if TYPE_CHECKING:
    from walkit_data.dataset.build import BuildSummary


def write_counts_plot(target: Path, summary: BuildSummary) -> None:
    """A bar chart of sequences per split and class (PNG, deterministic bytes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = list(summary.splits)
    figure, axis = plt.subplots(figsize=(6.0, 3.2), dpi=100)
    width = 0.2
    for offset, name in enumerate(CLASS_NAMES):
        values = [summary.splits[split]["per_class"][name] for split in splits]
        positions = [i + (offset - 1.5) * width for i in range(len(splits))]
        bars = axis.bar(positions, values, width, label=name)
        axis.bar_label(bars, fontsize=7)
    axis.set_xticks(range(len(splits)), splits)
    axis.set_ylabel("sequences")
    axis.set_title(f"{summary.sequences} sequences, {summary.frames} frames")
    axis.legend(fontsize=8, ncols=4, loc="upper right")
    figure.tight_layout()
    buffer = io.BytesIO()
    # No metadata: the same counts give the same bytes, so the manifest stays reproducible.
    figure.savefig(buffer, format="png", metadata={"Software": None})
    plt.close(figure)
    write_bytes(target, buffer.getvalue())


def _table(summary: BuildSummary) -> str:
    head = "| split | subjects | sequences | frames | windows | " + " | ".join(CLASS_NAMES) + " |"
    rule = "|---" * (5 + len(CLASS_NAMES)) + "|"
    lines = [head, rule]
    for split, entry in summary.splits.items():
        classes = " | ".join(str(entry["per_class"][name]) for name in CLASS_NAMES)
        subjects = ", ".join(entry["subjects"]) or "-"
        lines.append(
            f"| {split} | {subjects} | {entry['sequences']} | {entry['frames']} | "
            f"{entry['windows']} | {classes} |"
        )
    return "\n".join(lines)


# The card's sections in order, each a function of info.json and the build summary; the card is
# their texts, a blank line between them.


def _part(value: T | None, name: str) -> T:
    """A part of info.json every build writes (the card is written from the build's own)."""
    if value is None:
        raise DatasetError(f"info.json lacks {name}: not a build-balanced dataset", path=INFO_FILE)
    return value


def _source(info: DatasetInfo) -> DatasetSource:
    return _part(info.source, "source")


def _options(info: DatasetInfo, *keys: str) -> JsonObject:
    """The build's options (source.options), or one of their tables."""
    options: JsonValue = _part(_source(info).options, "source.options")
    for key in keys:
        options = options.get(key) if isinstance(options, dict) else None
    return _part(options if isinstance(options, dict) else None, ".".join(("options", *keys)))


def _number(options: JsonObject, key: str) -> float:
    value = options.get(key)
    if not isinstance(value, int | float):
        raise DatasetError(f"info.json source.options: {key} is not a number", path=INFO_FILE)
    return value


def _header(info: DatasetInfo, summary: BuildSummary) -> str:
    """Title, what the frames show, the counts plot."""
    return f"""# WALKit balanced frame dataset

Frames of the smart walker's lower RGB-D camera (the user's legs and feet), labelled with the
user's motion: STOP (0), WALK (1), turn right TR (2), turn left TL (3). Built by
`{_source(info).tool}` (`walkit-data build-balanced`) from `{_source(info).synced}/`.

![sequences per split and class](meta/counts.png)
"""


def _counts(info: DatasetInfo, summary: BuildSummary) -> str:
    """Sequences, frames and windows per split; untrimmed and transition frames."""
    untrimmed = _part(info.untrimmed, "untrimmed")
    splits = ("test",) if untrimmed.splits is None else untrimmed.splits
    spans = info.transitions
    frames, trials, seconds = (
        (0, 0, 0.0) if spans is None else (spans.frames, spans.trials, spans.seconds_around_change)
    )
    return f"""## Counts

{summary.sequences} sequences of {info.sequence_length} consecutive frames at {info.fps:g} Hz,
{summary.frames} frames; decoder inputs are sliding windows of {info.window} frames, stride 1,
inside a sequence ({info.sequence_length - info.window + 1} per sequence).

{_table(summary)}

Untrimmed trials ({", ".join(splits) or "none"}):
{untrimmed.trials} whole trials at 30 Hz, {untrimmed.frames} frames, under
`untrimmed/SXX/TYY/`.

Transition frames: {frames} frames of {trials} train
and validation trials, within {seconds:g} s of every label
change, at {info.fps:g} Hz, under `transitions/SXX/TYY/`.
"""


def _how_built(info: DatasetInfo, summary: BuildSummary) -> str:
    """Frame picking, class bounds, the draw, splits, images and masks."""
    options = _options(info)
    mask_options = _options(info, "masks")
    masks = _part(info.masks, "masks")
    images = _part(info.images, "images")
    return f"""## How it was built

- Every trial's 30 Hz frames are picked by time onto a {info.fps:g} Hz grid (nearest frame
  within {_number(options, "time_tolerance_ms"):.1f} ms; a dropped, duplicated or unreadable frame
  leaves a hole no sequence may span).
- A frame counts for a class only where the JOY, VEL and final (Xsens-corrected) labels all give
  it: the class starts at the later of JOY and VEL and ends at the earlier (where a missed
  press leaves JOY without a label, VEL and the final label decide). A sequence starts
  {options["margin_frames"]} frames after its class starts (reduced down to
  {options["min_margin_frames"]} when the class is short) and ends at least as far from its end.
  No sequence frame lies inside a transition's 95 % interval (transitions.parquet `t_lo_ns`,
  `t_hi_ns`): where a doubtful transition's interval reaches past that margin, the sequence moves
  away from it within its class, or the class gives no sequence in that trial.
- Every turn trial gives its TR or TL sequence; STOP and WALK are drawn to the same count per
  subject (seed {options["seed"]}), stratified by circuit and speed. When a trial cannot give
  its turn, the subject's other classes are reduced to keep every class at the same count.
- Splits are subject-wise: test {", ".join(summary.splits["test"]["subjects"]) or "-"},
  validation {", ".join(summary.splits["val"]["subjects"]) or "-"}, train the rest.
- Images are decoded from the recordings through `walkit_data.sync.FrameReader`, only for the
  selected frames, and written as PNG (compression level {options["png_compression"]}):
  RGB {images["rgb"].dtype} {images["rgb"].shape_text}, depth {images["depth"].dtype}
  {images["depth"].shape_text} in mm, masks {images["mask"].dtype} (255 = person).
- Human masks follow the reference study: a floor plane fitted to each trial's background depth
  image; foreground nearer than the floor by more than the floor depth tolerance
  ({mask_options["floor_tolerance"]}, raised in steps of
  {mask_options["tolerance_step"]} while the foreground exceeds
  {100 * _number(mask_options, "max_foreground"):.0f} % of the image); corrected by ROI
  ({mask_options["roi"] or "the whole frame"}), opening, closing, hole filling and opening.
  A mask of depth with more than
  {100 * _number(mask_options, "sun_invalid_fraction"):.1f} % zero/saturated pixels (sunlight) is
  flagged: `mask_valid` is false and `mask_reason` says why. Balanced set:
  {masks["balanced"].flagged} of {masks["balanced"].frames} masks flagged; untrimmed:
  {masks["untrimmed"].flagged} of {masks["untrimmed"].frames}.
"""


def _files(info: DatasetInfo, summary: BuildSummary) -> str:
    """Every file of the dataset and its columns."""
    embedded = info.embed_images
    image_note = (
        "`rgb`, `depth` and `mask` (the PNG bytes, the hub's `Image` feature) besides the paths"
        if embedded
        else "no image bytes: the `*_path` columns name the PNG files (`--embed-images` packs them)"
    )
    return f"""## Files

- `data/{{train,validation,test}}-NNNNN-of-NNNNN.parquet`: one row per frame, one file (or
  shards) per split as the Hugging Face hub names them: split, subject, trial, sequence_id,
  position (0..{info.sequence_length - 1} in the sequence), frame_index (30 Hz index in the
  trial), t_ns (walker clock), label (a ClassLabel STOP/WALK/TR/TL), label_name (its name;
  null for -1, no label), rgb_path, depth_path, mask_path (relative to this folder),
  mask_valid, mask_reason (why a mask is flagged; null for a valid mask); {image_note}.
- `meta/sequences.parquet`: one row per sequence (first/last frame_index, label, split,
  circuit, speed_mps).
- `meta/info.json`: counts, options, skipped trials with reasons, sha256 of the synced inputs.
- `meta/trials/SXX_TYY.json`: per trial, the floor plane and each frame's mask verdict.
- `untrimmed/SXX/TYY/frames.parquet` and its images: whole trials of the test subjects (and
  of the validation subjects with `--untrimmed-splits test,val`), 30 Hz, same columns (split
  says which, sequence_id -1).
- `transitions/SXX/TYY/frames.parquet` and its images: the train and validation trials' frames
  around every label change, {info.fps:g} Hz, same columns (sequence_id = the span in the
  trial, position in the span, label per frame): what a decoder needs to place a transition.
- `manifest.json`: sha256 of every file; `walkit-data dataset verify .` rechecks it.
{_embedded_configs(embedded)}"""


def _embedded_configs(embedded: bool) -> str:
    """Where the transitions and untrimmed configs live in an image-embedded build."""
    if not embedded:
        return ""
    return """- `transitions/{train,validation}-NNNNN-of-NNNNN.parquet` and
  `untrimmed/{test,validation}-NNNNN-of-NNNNN.parquet` (beside the per-trial `SXX/` folders):
  the same rows as the per-trial tables (sorted by subject, trial, then table order) with
  `rgb`, `depth`, `mask` as the hub's `Image`, at most 500 MiB each; the card's `transitions`
  and `untrimmed` configs read these, so no config needs a PNG file. Read either these shards
  or the per-trial tables (`transitions/*/*/frames.parquet`), not the folder as a whole.
- `walkit-data dataset push` of this build uploads only the shards of the three configs, this
  card and meta/info.json, meta/sequences.parquet, meta/counts.png (no PNG folder, per-trial
  table, trial record or manifest.json).
"""


_CONFIG_TEXT = {
    "balanced": "`balanced` (the default: `data/`)",
    "transitions": "`transitions`",
    "untrimmed": "`untrimmed`",
}
_THREE_CONFIGS = (
    "The front matter declares three configs: `balanced` (the default: `data/`), `transitions` and"
    "\n`untrimmed`, each with its splits (`validation` is the contract's `val`)."
)


def _configs_sentence(configs: list[str]) -> str:
    """The configs the front matter declares, in words (the build's usual three as ever)."""
    if configs == list(_CONFIG_TEXT):
        return _THREE_CONFIGS
    named = [_CONFIG_TEXT.get(name, f"`{name}`") for name in configs]
    listed = named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1]
    count = {1: "one config", 2: "two configs"}.get(len(named), f"{len(named)} configs")
    return (
        f"The front matter declares {count}: {listed}, each with its splits\n"
        "(`validation` is the contract's `val`)."
    )


def _loading(info: DatasetInfo, summary: BuildSummary, configs: list[str] | None = None) -> str:
    """pandas, PyTorch, `datasets` and DuckDB examples (a test runs them); the configs named
    are those of the front matter (all three when None)."""
    configs = list(_CONFIG_TEXT) if configs is None else configs
    untrimmed_example = (
        'untrimmed = load_dataset("dataset/", "untrimmed")  # whole test trials at 30 Hz\n'
        if "untrimmed" in configs
        else ""
    )
    return f"""## Loading

{_configs_sentence(configs)} Run from the folder
that holds `dataset/`:

```python
import pandas as pd

columns = ["split", "subject", "trial", "sequence_id", "frame_index", "label", "rgb_path"]
frames = pd.read_parquet("dataset/data", columns=columns)  # every shard of every split
print(frames.groupby(["split", "label"]).size())
```

```python
from torch.utils.data import DataLoader

from walkit_data.dataset.loaders import WalkitFrames

train = WalkitFrames("dataset/", split="train", unit="window", kind="add", tensors=True)
x, y = next(iter(DataLoader(train, batch_size=8, shuffle=True)))
print(x.shape, y)  # 8×3×224×224 ADD inputs in [0, 1], class ids
```

```python
from datasets import load_dataset

splits = load_dataset("dataset/")  # train, validation, test of the balanced config
print(splits, splits["train"].features["label"].names)
{untrimmed_example}```

```python
import duckdb

query = \"\"\"
    SELECT split, label, count(*) AS frames, count(DISTINCT subject) AS subjects
    FROM 'dataset/data/*.parquet' GROUP BY ALL ORDER BY ALL
\"\"\"
print(duckdb.sql(query))
```
"""


def _skipped(info: DatasetInfo, summary: BuildSummary) -> str:
    """The trials left out, and the sequences dropped for balance, with reasons."""
    skipped_lines = (
        "\n".join(
            f"- {s['subject']}/{s['trial']}{' ' + str(s['class']) if s['class'] else ''}: "
            f"{s['reason']}"
            for s in _part(info.skipped, "skipped")
        )
        or "- none"
    )
    dropped_lines = (
        "\n".join(
            f"- {s['subject']}/{s['trial']} {s['class']}: {s['reason']}"
            for s in _part(info.dropped_for_balance, "dropped_for_balance")
        )
        or "- none"
    )
    return f"""## Skipped trials

{skipped_lines}

Dropped to keep the classes balanced:

{dropped_lines}
"""


_LIMITS = """## Limits

- Labels come from the JOY, VEL and Xsens streams, not from a human annotator; sequences keep
  away from class boundaries, so the balanced set holds no transition frames (`transitions/`
  and `untrimmed/` do).
- Depth corrupted by sunlight gives flagged masks; the RGB frames are kept.
- The floor plane assumes a flat floor; masks lose the lowest part of the feet (closer to the
  floor than the tolerance).
"""


def _limits(info: DatasetInfo, summary: BuildSummary) -> str:
    """What the labels and masks cannot do."""
    return _LIMITS


_SECTIONS = (_header, _counts, _how_built, _files, _loading, _skipped, _limits)


def write_card(
    target: Path, info: DatasetInfo, summary: BuildSummary, *, front_matter: str = ""
) -> None:
    """Write the dataset card: what the dataset is, how it was built, counts, options, limits.

    Args:
        target: dataset/README.md.
        info: the dataset's info.json.
        summary: the build's summary.
        front_matter: the hub's YAML header (`hub.card_front_matter`), first in the file; the
            text names the configs it declares (all three when there is none).
    """
    from walkit_data.dataset.hub import config_names

    configs = config_names(front_matter) if front_matter else list(_CONFIG_TEXT)
    texts = [
        _loading(info, summary, configs) if section is _loading else section(info, summary)
        for section in _SECTIONS
    ]
    write_text(target, front_matter + "\n".join(texts))
