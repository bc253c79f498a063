"""The QC report: static HTML (index + a page per trial), qc.json and a Markdown summary.

Everything is a local file: no external URL, vanilla JavaScript inline, images beside the pages.
"""

from __future__ import annotations

import html
import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from walkit_data import palette
from walkit_data.atomic import write_text
from walkit_data.contracts import SCHEMA_VERSION
from walkit_data.formats import reports
from walkit_data.formats.json_fields import Fields
from walkit_data.formats.reports import (
    AcquisitionFindings,
    QcCheck,
    QcFinding,
    QcOptions,
    QcReport,
    QcTrial,
)

VERDICT_COLOURS = {"PASS": "#2e7d32", "WARN": "#ef8f00", "FAIL": "#c62828"}

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em} h2{font-size:1.15em;margin-top:1.4em}
table{border-collapse:collapse;font-size:.86em}
th,td{border:1px solid #ddd;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#f3f3f3;cursor:pointer;user-select:none;white-space:nowrap}
th.sorted-asc::after{content:" \\25B2"} th.sorted-desc::after{content:" \\25BC"}
tr:nth-child(even) td{background:#fafafa}
.v{font-weight:bold;color:#fff;border-radius:3px;padding:0 .4em;margin:1px;display:inline-block}
.PASS{background:#2e7d32} .WARN{background:#ef8f00} .FAIL{background:#c62828}
.num{text-align:right;font-variant-numeric:tabular-nums}
.filters label{margin-right:1em} .muted{color:#777}
.reviewed{color:#1565c0;font-weight:bold} .rejected{color:#c62828;font-weight:bold}
.thumbs figure{display:inline-block;margin:0 .8em .8em 0;text-align:center;font-size:.8em}
.thumbs img{border:1px solid #ccc;image-rendering:pixelated;width:160px}
pre{margin:0;font-size:.85em;white-space:pre-wrap}
"""

_INDEX_JS = """
(function () {
  var table = document.getElementById('trials');
  var body = table.tBodies[0];
  var rows = Array.prototype.slice.call(body.rows);
  var selects = document.querySelectorAll('select[data-filter]');
  function fill(select) {
    var key = select.getAttribute('data-filter');
    var seen = {};
    rows.forEach(function (r) { seen[r.getAttribute('data-' + key)] = true; });
    Object.keys(seen).sort().forEach(function (v) {
      var o = document.createElement('option'); o.value = v; o.textContent = v;
      select.appendChild(o);
    });
    select.addEventListener('change', apply);
  }
  function apply() {
    var shown = 0;
    rows.forEach(function (r) {
      var ok = true;
      selects.forEach(function (s) {
        var key = s.getAttribute('data-filter');
        if (s.value && r.getAttribute('data-' + key) !== s.value) { ok = false; }
      });
      r.style.display = ok ? '' : 'none';
      if (ok) { shown += 1; }
    });
    document.getElementById('shown').textContent = shown + ' of ' + rows.length + ' trials';
  }
  selects.forEach(fill);
  var heads = table.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener('click', function () {
      var asc = !th.classList.contains('sorted-asc');
      Array.prototype.forEach.call(heads, function (h) {
        h.classList.remove('sorted-asc', 'sorted-desc');
      });
      th.classList.add(asc ? 'sorted-asc' : 'sorted-desc');
      var numeric = th.getAttribute('data-type') === 'num';
      rows.sort(function (a, b) {
        var x = a.cells[col].getAttribute('data-sort') || a.cells[col].textContent;
        var y = b.cells[col].getAttribute('data-sort') || b.cells[col].textContent;
        var c;
        if (numeric) {
          var fx = parseFloat(x), fy = parseFloat(y);
          if (isNaN(fx)) { fx = -Infinity; } if (isNaN(fy)) { fy = -Infinity; }
          c = fx - fy;
        } else { c = x < y ? -1 : (x > y ? 1 : 0); }
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
  apply();
})();
"""

INDEX_COLUMNS: list[tuple[str, str, str]] = [
    # (key in the record's `row`, header, type)
    ("trial_id", "trial", "text"),
    ("subject", "subject", "text"),
    ("circuit", "circuit", "text"),
    ("speed_mps", "speed (m/s)", "num"),
    ("verdict", "verdict", "verdict"),
    ("review", "review", "text"),
    ("flags", "flags", "text"),
    ("joy_xsens_ms", "|JOY−Xsens| max (ms)", "num"),
    ("vel_xsens_ms", "|VEL−Xsens| max (ms)", "num"),
    ("dropout_s", "dropouts (s)", "num"),
    ("fallbacks", "fallback transitions", "num"),
    ("missing_presses", "missing presses", "num"),
    ("extra_presses", "extra presses", "num"),
    ("dropped_frames", "dropped frames", "num"),
    ("depth_pct", "depth invalid (%)", "num"),
    ("clock_sd_ms", "clock ± (ms)", "num"),
    ("turn_sequences", "turn sequences", "num"),
]

_RANK = {"PASS": 0, "WARN": 1, "FAIL": 2}


def _e(x: object) -> str:
    return html.escape("" if x is None else str(x))


def _verdict(v: str) -> str:
    return f'<span class="v {_e(v)}">{_e(v)}</span>'


# A person's decision beside the checks' verdict (inline: the style sheet of unreviewed
# pages stays as it was).
STATE_COLOURS = {"REVIEWED": "#1565c0", "REJECTED": "#5d4037"}
STATE_TITLES = {
    "REVIEWED": "a person looked at this trial and accepted it",
    "REJECTED": "a person looked at this trial and left it out of the dataset",
}


def _state_badge(state: str) -> str:
    return (
        f'<span class="v {_e(state)}" style="background:{STATE_COLOURS[state]}" '
        f'title="{_e(STATE_TITLES[state])}">{_e(state)}</span>'
    )


def _verdict_and_state(row: dict[str, Any]) -> str:
    """The checks' verdict, then REVIEWED or REJECTED when a person decided on the trial."""
    state = str(row.get("state"))
    badge = _verdict(str(row.get("verdict")))
    return f"{badge} {_state_badge(state)}" if state in STATE_COLOURS else badge


def _cell(key: str, kind: str, row: dict[str, Any]) -> str:
    value = row.get(key)
    if key == "trial_id":
        page = row.get("page")
        link = f'<a href="{_e(page)}">{_e(value)}</a>' if page else _e(value)
        return f"<td>{link}</td>"
    if key == "flags":
        items = row.get("flag_items") or []
        badges = " ".join(
            f'<span class="v {_e(v)}" title="{_e(v)}">{_e(c)}</span>' for c, v in items
        )
        return f'<td data-sort="{_e(value)}">{badges}</td>'
    if key == "review":
        return f'<td class="{_e(_review_class(value))}">{_e(value)}</td>'
    if kind == "verdict":
        return f'<td data-sort="{_RANK.get(str(value), 3)}">{_verdict_and_state(row)}</td>'
    if kind == "num":
        if value is None:
            text = ""
        elif isinstance(value, float):
            text = f"{value:.0f}" if abs(value) >= 10 else f"{value:.3g}"
        else:
            text = str(value)
        sort = "" if value is None else str(value)
        return f'<td class="num" data-sort="{_e(sort)}">{_e(text)}</td>'
    return f"<td>{_e(value)}</td>"


def _review_class(status: object) -> str:
    return {"accepted": "reviewed", "rejected": "rejected"}.get(str(status), "")


def _review_section(review: dict[str, Any] | None) -> str:
    """The trial page's account of its review: status, note, each change and each misfit."""
    if not review or review.get("status") is None:
        return '<p class="muted">not reviewed</p>'
    status = str(review["status"])
    label = {"accepted": "reviewed, accepted", "rejected": "rejected"}.get(status, status)
    lines = [
        f'<p id="review-status" class="{_review_class(status)}">{_e(label)}'
        f" (review version {_e(review.get('version'))})"
        + (f": {_e(review['note'])}" if review.get("note") else "")
        + "</p>"
    ]

    def rows(items: list[dict[str, Any]], extra: bool) -> str:
        return "".join(
            f'<tr><td>{_e(c.get("name") or c["index"])}</td><td class="num">{c["t_s"]:.3f}</td>'
            f'<td class="num">{c["shift_ms"]:+.0f}</td>'
            f'<td class="num">{_fmt_ms(c.get("net_ms"))}</td><td>{_e(c["author"])}</td>'
            f"<td>{_e(c['at'])}</td><td>{_e(c['note'])}</td>"
            + (f"<td>{_e(c['reason'])}</td>" if extra else "")
            + "</tr>"
            for c in items
        )

    head = (
        "<tr><th>transition</th><th>to (s)</th><th>this step (ms)</th>"
        "<th>from automatic (ms)</th><th>author</th><th>when</th><th>note</th>"
    )
    if review.get("changes"):
        lines.append(
            '<p class="muted">Every correction in the order made (the page and ELAN alike); '
            "the last one of a transition is where it is now. <i>this step</i>: the move from "
            "the time before it; <i>from automatic</i>: the net move from the time the labelling "
            "rules gave.</p>"
            f'<table id="review-changes"><thead>{head}</tr></thead>'
            f"<tbody>{rows(review['changes'], False)}</tbody></table>"
        )
    if review.get("misfits"):
        lines.append(
            "<p>Corrections that no longer fit the labels (not applied):</p>"
            f'<table id="review-misfits"><thead>{head}<th>why not</th></tr></thead>'
            f"<tbody>{rows(review['misfits'], True)}</tbody></table>"
        )
    return "\n".join(lines)


def write_index(
    out: Path,
    records: list[dict[str, Any]],
    meta: dict[str, Any],
    acquisition: Sequence[dict[str, Any]] = (),
) -> Path:
    """Write reports/index.html: the acquisition's findings, then one row per trial (sortable,
    filterable, a link per trial).

    Args:
        out: the report folder.
        records: one record per trial (from the pipeline).
        meta: run information shown in the header.
        acquisition: the acquisition-wide findings (`qc.check_acquisition`), stated once.

    Returns:
        The path written.
    """
    counts = Counter(r["row"]["verdict"] for r in records)
    head = "".join(
        f'<th data-type="{"num" if kind in ("num", "verdict") else "text"}">{_e(title)}</th>'
        for _, title, kind in INDEX_COLUMNS
    )
    rows = []
    for r in records:
        row = r["row"]
        attrs = " ".join(
            f'data-{k}="{_e(row.get(k))}"' for k in ("subject", "circuit", "speed_mps", "verdict")
        )
        cells = "".join(_cell(key, kind, row) for key, _, kind in INDEX_COLUMNS)
        rows.append(f"<tr {attrs}>{cells}</tr>")
    filters = "".join(
        f'<label>{name} <select data-filter="{key}"><option value="">all</option></select></label>'
        for key, name in (
            ("subject", "subject"),
            ("circuit", "circuit"),
            ("speed_mps", "speed"),
            ("verdict", "verdict"),
        )
    )
    summary = ", ".join(f"{_verdict(v)} {counts.get(v, 0)}" for v in ("PASS", "WARN", "FAIL"))
    states = Counter(str(r["row"]["state"]) for r in records if r["row"].get("state"))
    if states:  # a person's decisions, beside the checks' verdicts
        summary += "; decided by a person: " + ", ".join(
            f"{_state_badge(state)} {n}"
            for state, n in sorted(states.items())
            if state in STATE_COLOURS
        )
        summary += (
            " (REVIEWED: looked at and accepted; REJECTED: looked at and left out of the "
            "dataset; the verdict beside it is still the checks')"
        )
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>walkit-data label QC</title><style>{_CSS}</style></head>
<body>
<h1>Label QC — {_e(meta.get("synced"))}</h1>
<p>{len(records)} trials: {summary}. Thresholds: {_e(meta.get("thresholds"))}.
Machine-readable: <a href="qc.json">qc.json</a>, summary: <a href="summary.md">summary.md</a>.</p>
{_acquisition_section(acquisition)}
<div class="filters">{filters}<span id="shown" class="muted"></span></div>
<p class="muted">Click a column header to sort.</p>
<table id="trials"><thead><tr>{head}</tr></thead>
<tbody>
{chr(10).join(rows)}
</tbody></table>
<script>{_INDEX_JS}</script>
</body></html>
"""
    path = out / "index.html"
    write_text(path, doc)
    return path


def _acquisition_section(findings: Sequence[dict[str, Any]]) -> str:
    """The acquisition-wide findings: true of every trial, so stated here once, not per trial."""
    if not findings:
        return ""
    rows = "".join(
        f"<tr><td>{_e(f['check'])}</td><td>{_verdict(f['verdict'])}</td><td>{_e(f['message'])}"
        + "".join(
            f"<br>{_e(n['note'])}" + (f" ({n['trials']} trials)" if n.get("only_trials") else "")
            for n in f.get("measurements", {}).get("notes", [])
        )
        + "</td><td><details><summary>measurements</summary><pre>"
        f"{_e(json.dumps(f.get('measurements', {}), indent=1, default=str))}"
        "</pre></details></td></tr>"
        for f in findings
    )
    return (
        '<h2 id="acquisition">Acquisition</h2>\n'
        '<p class="muted">True of the whole acquisition: stated once here, not in the trials\' '
        "verdicts.</p>\n"
        '<table id="acquisition-findings"><thead><tr><th>check</th><th>verdict</th>'
        f"<th>message</th><th>measurements</th></tr></thead>\n<tbody>{rows}</tbody></table>\n"
        "<h2>Trials</h2>"
    )


def _fmt_ms(x: float | None) -> str:
    return "" if x is None else f"{x:+.0f}"


def _transition_cell(key: str, value: Any) -> str:
    if key in ("name", "origin", "flags"):
        return f"<td>{_e(value)}</td>"
    if key == "final_s":
        return f'<td class="num">{_e("" if value is None else f"{value:.3f}")}</td>'
    return f'<td class="num">{_e(_fmt_ms(value))}</td>'


def trial_page(record: dict[str, Any]) -> str:
    """The HTML of one trial's page (paths relative to the page's folder).

    Args:
        record: the trial's record (row, findings, transitions, images).

    Returns:
        The document.
    """
    row = record["row"]
    findings = record.get("findings", [])
    frows = "".join(
        f"<tr><td>{_e(f['check'])}</td><td>{_verdict(f['verdict'])}</td><td>{_e(f['message'])}</td>"
        f"<td><details><summary>measurements</summary><pre>"
        f"{_e(json.dumps(f.get('measurements', {}), indent=1, default=str))}"
        "</pre></details></td></tr>"
        for f in findings
    )
    trows = "".join(
        "<tr>"
        + "".join(
            _transition_cell(k, t.get(k))
            for k in (
                "name",
                "final_s",
                "joy_ms",
                "vel_ms",
                "rule_ms",
                "xsens_ms",
                "origin",
                "flags",
            )
        )
        + "</tr>"
        for t in record.get("transitions", [])
    )
    timeline = record.get("timeline")
    img = (
        f'<img src="{_e(timeline)}" alt="timeline of {_e(row["trial_id"])}" width="792">'
        if timeline
        else "<p>no timeline</p>"
    )
    thumbs = record.get("thumbnails") or []
    thumbs_html = (
        "".join(
            f'<figure><img src="{_e(t["src"])}" alt="{_e(t["caption"])}">'
            f"<figcaption>{_e(t['caption'])}</figcaption></figure>"
            for t in thumbs
        )
        if thumbs
        else f'<p class="muted">{_e(record.get("thumbnail_note") or "no camera thumbnails")}</p>'
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>{_e(row["trial_id"])} — label QC</title><style>{_CSS}</style></head>
<body>
<p><a href="../index.html">&larr; all trials</a></p>
<h1>{_e(row["trial_id"])} {_verdict_and_state(row)}</h1>
<p>circuit {_e(row.get("circuit"))}, {_e(row.get("direction"))}, {_e(row.get("speed_mps"))} m/s;
synced folder <code>{_e(record.get("synced_dir"))}</code></p>
<h2>Review</h2>
{_review_section(record.get("review"))}
<h2>Timeline</h2>
{img}
<p class="muted">Bands: final, Xsens, VEL, JOY labels ({palette.class_caption()}).
Raster: foot contacts lh lt rh rt at 60 Hz, dropouts shaded red. Vertical lines:
final transitions, labelled with their origin, each in a grey band: its 95 % interval (the error
of its origin, widened where JOY or the walker's motion contradicts it; no balanced frame is
taken inside it); triangles: JOY presses.</p>
<h2>Transitions</h2>
<p class="muted">final_s: seconds from the first frame; other columns: ms relative to the final
transition.</p>
<table><thead><tr><th>transition</th><th>final (s)</th><th>JOY (ms)</th><th>VEL (ms)</th>
<th>reference rule (ms)</th><th>Xsens (ms)</th><th>origin</th><th>flags</th></tr></thead>
<tbody>{trows}</tbody></table>
<h2>Camera at each transition</h2>
<div class="thumbs">{thumbs_html}</div>
<h2>Findings</h2>
<p class="muted">What is wrong with this trial; findings true of the whole acquisition are on
the <a href="../index.html#acquisition">index</a>.</p>
<table><thead><tr><th>check</th><th>verdict</th><th>message</th><th>measurements</th></tr></thead>
<tbody>{frows}</tbody></table>
</body></html>
"""


def write_qc_json(
    out: Path,
    records: list[dict[str, Any]],
    meta: dict[str, Any],
    acquisition: Sequence[dict[str, Any]] = (),
) -> Path:
    """Write reports/qc.json: schema_version, run information, the acquisition's findings
    (stated once) and per-trial findings.

    Args:
        out: the report folder.
        records: trial records.
        meta: run information (thresholds, options, the checks' registry).
        acquisition: the acquisition-wide findings.

    Returns:
        The path written.
    """
    report = QcReport(
        schema_version=SCHEMA_VERSION,
        synced=meta["synced"],
        thresholds=meta["thresholds"],
        threshold_values=meta["threshold_values"],
        parameters=meta["parameters"],
        options=QcOptions(**meta["options"]),
        checks=tuple(QcCheck.read(Fields(check)) for check in meta["checks"]),
        verdicts=dict(Counter(r["row"]["verdict"] for r in records)),
        acquisition=AcquisitionFindings(
            verdict=_worst([str(f["verdict"]) for f in acquisition]),
            findings=tuple(QcFinding.read(Fields(f)) for f in acquisition),
        ),
        trials=tuple(_qc_trial(r) for r in records),
    )
    return reports.dump(report, out)


def _qc_trial(record: dict[str, Any]) -> QcTrial:
    """qc.json's record of a trial, from label-qc's (row, transitions, findings, review)."""
    row = record["row"]
    return QcTrial(
        subject=row["subject"],
        trial=row["trial"],
        circuit=row.get("circuit"),
        direction=row.get("direction"),
        speed_mps=row.get("speed_mps"),
        verdict=row["verdict"],
        page=row.get("page"),
        transitions=tuple(record.get("transitions", [])),
        findings=tuple(QcFinding.read(Fields(f)) for f in record.get("findings", [])),
        review=record.get("review", {"status": None}),
        state=row["state"] if row.get("state") else None,
    )


def summary_markdown(
    records: list[dict[str, Any]],
    meta: dict[str, Any],
    acquisition: Sequence[dict[str, Any]] = (),
) -> str:
    """The Markdown summary: verdict counts, the acquisition's findings, the non-passing trial
    findings, origin counts.

    Args:
        records: trial records.
        meta: run information.
        acquisition: the acquisition-wide findings.

    Returns:
        Markdown text.
    """
    counts = Counter(r["row"]["verdict"] for r in records)
    origins: Counter[str] = Counter()
    for r in records:
        for t in r.get("transitions", []):
            origins[str(t.get("origin"))] += 1
    lines = [
        f"# Label QC: {meta.get('synced')}",
        "",
        f"{len(records)} trials — PASS {counts.get('PASS', 0)}, WARN {counts.get('WARN', 0)}, "
        f"FAIL {counts.get('FAIL', 0)}. Thresholds: {meta.get('thresholds')}.",
        "",
        "Final transitions by origin: "
        + (", ".join(f"{k} {v}" for k, v in sorted(origins.items())) or "none"),
        "",
    ]
    reviews = Counter(
        str((r.get("review") or {}).get("status"))
        for r in records
        if (r.get("review") or {}).get("status")
    )
    if reviews:
        lines += [
            "Reviewed: " + ", ".join(f"{k} {v}" for k, v in sorted(reviews.items())),
            "",
        ]
    lines += _acquisition_markdown(acquisition)
    # The registry's order (meta["checks"]), then any other finding (a failed trial's, a review's).
    per_check: dict[str, Counter[str]] = {
        str(c["name"]): Counter() for c in meta.get("checks", []) if c.get("scope") == "trial"
    }
    for r in records:
        for f in r.get("findings", []):
            per_check.setdefault(str(f["check"]), Counter())[str(f["verdict"])] += 1
    lines += ["| check | PASS | WARN | FAIL |", "|---|---|---|---|"]
    for check, c in per_check.items():
        if not c:
            continue
        lines.append(f"| {check} | {c.get('PASS', 0)} | {c.get('WARN', 0)} | {c.get('FAIL', 0)} |")
    lines += ["", "| trial | verdict | check | message |", "|---|---|---|---|"]
    for r in records:
        for f in r.get("findings", []):
            if f["verdict"] != "PASS":
                msg = str(f["message"]).replace("|", "\\|")
                lines.append(f"| {r['row']['trial_id']} | {f['verdict']} | {f['check']} | {msg} |")
    if lines[-1] == "|---|---|---|---|":
        lines.append("| — | PASS | — | every check passed |")
    lines.append("")
    return "\n".join(lines)


def _acquisition_markdown(findings: Sequence[dict[str, Any]]) -> list[str]:
    """The acquisition-wide findings, each once, with the notes they rest on."""
    if not findings:
        return []
    lines = [
        f"Acquisition: {_worst([str(f['verdict']) for f in findings])} (true of every trial, "
        "stated once, not in the trials' verdicts)",
        "",
    ]
    for f in findings:
        lines.append(f"- {f['verdict']} {f['check']}: {f['message']}")
        for n in f.get("measurements", {}).get("notes", []):
            only = f" ({n['trials']} trials)" if n.get("only_trials") else ""
            lines.append(f"  - {n['note']}{only}")
    lines.append("")
    return lines


def _worst(verdicts: list[str]) -> str:
    return max(verdicts, key=lambda v: _RANK.get(v, 0), default="PASS")
