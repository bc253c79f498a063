"""synced/README.md: what the folder holds and how to query it as it stands (DuckDB, polars)."""

from __future__ import annotations

from pathlib import Path
from typing import Final

from walkit_data.atomic import write_text

README_FILE: Final = "README.md"
TITLE: Final = "# synced/ (written by `walkit-data sync`)"

README_TEXT: Final = f"""{TITLE}

One folder per trial, `SXX/TYY/`, as `synced/index.parquet` lists them (subject, trial, circuit,
direction, speed_mps, status, reasons). Every per-trial Parquet file starts with `subject` and
`trial` columns, so a query over all trials needs no filename parsing; missing values are nulls
(aggregates skip them); foot contacts without an Xsens recording are -1.

- `frames.parquet`: one row per camera frame: frame_index, t_ns (walker clock, ns), rgb_ref,
  depth_ref, v_ref, w_ref, v_odom, w_odom, lh lt rh rt (foot contacts at the frame).
- `events.parquet`: native-rate events: source (joy|vel|trigger|gait), kind, t_ns, value.
- `xsens.parquet`: the Xsens samples at 60 Hz on the walker clock.
- `sync.json`: the clock model and its evidence.
- `labels.parquet`, `transitions.parquet` (written by `walkit-data label-qc`): the label ids
  (0 STOP, 1 WALK, 2 TR, 3 TL, -1 none) and beside each its name (`label_name`, ...,
  `from_label_name`, `to_label_name`; dictionary-encoded, null where there is no label).

Run from the folder that holds `synced/`, after `walkit-data label-qc`:

```python
import duckdb

query = \"\"\"
    SELECT f.subject, l.label_name, count(*) AS frames, avg(f.v_odom) AS mean_v_odom
    FROM read_parquet('synced/*/*/frames.parquet') AS f
    JOIN read_parquet('synced/*/*/labels.parquet') AS l USING (subject, trial, frame_index)
    GROUP BY ALL ORDER BY ALL
\"\"\"
print(duckdb.sql(query))
```

```python
import polars as pl

frames = pl.scan_parquet("synced/*/*/frames.parquet")
labels = pl.scan_parquet("synced/*/*/labels.parquet").select(
    "subject", "trial", "frame_index", "label_name"
)
per_label = (
    frames.join(labels, on=["subject", "trial", "frame_index"])
    .group_by("subject", "label_name")
    .agg(pl.len().alias("frames"), pl.col("v_odom").mean().alias("mean_v_odom"))
    .sort("subject", "label_name")
)
print(per_label.collect())
```
"""


def write_readme(out: Path) -> bool:
    """Write synced/README.md unless it is there already or a README sync did not write is.

    Returns:
        Whether it was written (a rerun leaves an unchanged one, and its time, as they are).
    """
    target = Path(out) / README_FILE
    if target.exists():
        try:
            text = target.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            return False
        if text == README_TEXT or text.split("\n", 1)[0] != TITLE:  # a person's own: kept
            return False
    write_text(target, README_TEXT)
    return True
