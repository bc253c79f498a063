"""One chain of corrections from the page and from ELAN: page, then ELAN, then page keeps all
three in order, each from the time before it; label-qc applies the last and the report shows
every step and the net move from the automatic time."""

from __future__ import annotations

import json
import urllib.request
from pathlib import Path
from typing import Any

import pandas as pd

from shared_acquisition import Acquisition
from walkit_data.formats.review import read_review
from walkit_data.labelling.pipeline import label_qc
from walkit_data.review.elan import export_elan, import_elan
from walkit_data.review.server import CONFIG_ID, TOKEN_HEADER, make_server, running

from .test_elan import edit, final_rows, set_edge


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as response:
        return bytes(response.read())


def page_save(url: str, trial: str, moves: dict[int, int], status: str = "pending") -> Any:
    """Save as review.js does: load the page and its data, move transitions by `moves` (ms),
    post the history it loaded and the new corrections, with the page's token."""
    page = get(f"{url}/review/{trial}").decode()
    token = json.loads(
        page.split(f'<script id="{CONFIG_ID}" type="application/json">')[1].split("</script>")[0]
    )["token"]
    data = json.loads(get(f"{url}/api/trial/{trial}"))
    t0 = int(data["t0_ns"])
    saved = [
        {**c, "t_ns": int(c["t_ns"]), "previous_t_ns": int(c["previous_t_ns"])}
        for c in data["review"]["corrections"]
    ]
    latest = {c["index"]: c["t_ns"] for c in saved}
    new = []
    for item in data["transitions"]["final"]:
        if item["index"] not in moves:
            continue
        before = latest.get(item["index"], t0 + item["t_ns"])
        new.append(
            {
                "index": item["index"],
                "from_label": item["from_label"],
                "to_label": item["to_label"],
                "t_ns": before + moves[item["index"]] * 1_000_000,
                "previous_t_ns": before,
                "author": data["author"],
                "at": "2026-12-22T09:00:00.000Z",
                "note": "",
            }
        )
    body = {**data["review"], "status": status, "corrections": [*saved, *new]}
    request = urllib.request.Request(
        f"{url}/review/{trial}",
        data=json.dumps(body).encode(),
        method="POST",
        headers={"Content-Type": "application/json", "Origin": url, TOKEN_HEADER: token},
    )
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


def test_page_then_elan_then_page_keeps_all_three(
    one_trial_copy: Acquisition, tmp_path: Path
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial = synced / "S01" / "T01"
    table = pd.read_parquet(trial / "transitions.parquet")
    auto_ns = int(table[(table["stream"] == "final") & (table["index"] == 1)]["t_ns"].iloc[0])
    t0 = int(pd.read_parquet(trial / "frames.parquet")["t_ns"].min())
    server = make_server(synced, reports, port=0, author="dana")
    with running(server) as url:
        assert page_save(url, "S01/T01", {1: 200})["version"] == 1

        elan = tmp_path / "elan"
        assert export_elan(synced, elan, video=False).errors == []
        eaf = elan / "S01_T01.eaf"
        at = final_rows(eaf)[1][1]
        assert at == round((auto_ns + 200_000_000 - t0) / 1e6)  # the page's edit, shown in ELAN
        edit(eaf, lambda rows: set_edge(rows, 1, end=at + 300))  # only the end: an overlap
        summary = import_elan(elan, synced, author="ana")
        assert (summary.errors, summary.corrections) == ([], 1)

        # The page loads import-elan's file and saves a third move of the same transition.
        saved = page_save(url, "S01/T01", {1: -100}, status="accepted")
        assert saved["version"] == 3
    review = read_review(trial)
    assert review is not None
    chain = [(c.author, c.previous_t_ns, c.t_ns) for c in review.corrections]
    elan_ns = t0 + (at + 300) * 1_000_000
    assert chain == [
        ("dana", auto_ns, auto_ns + 200_000_000),
        ("ana", auto_ns + 200_000_000, elan_ns),
        ("dana", elan_ns, elan_ns - 100_000_000),
    ]

    label_qc(synced, reports, jobs=1, thumbnails=False, show_progress=False)
    table = pd.read_parquet(trial / "transitions.parquet")
    final = table[(table["stream"] == "final") & (table["index"] == 1)].iloc[0]
    assert (int(final["t_ns"]), final["origin"]) == (elan_ns - 100_000_000, "manual")
    record = next(t for t in json.loads((reports / "qc.json").read_text())["trials"])
    steps = [(c["shift_ms"], c["net_ms"]) for c in record["review"]["changes"]]
    net_ms = round((elan_ns - 100_000_000 - auto_ns) / 1e6, 1)
    assert steps == [
        (200.0, 200.0),
        (round((elan_ns - auto_ns) / 1e6 - 200, 1), round((elan_ns - auto_ns) / 1e6, 1)),
        (-100.0, net_ms),
    ]
    assert record["state"] == "REVIEWED"
    page = (reports / "trials" / "S01_T01.html").read_text()
    changes = page.split('<table id="review-changes">')[1].split("</table>")[0]
    assert changes.count("<tr>") == 4  # the header and the three steps
    assert f'<td class="num">{net_ms:+.0f}</td><td>dana</td>' in changes
    assert ">REVIEWED</span>" in page


def test_a_page_save_that_rewrites_or_breaks_the_chain_is_refused(
    one_trial_copy: Acquisition,
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial = synced / "S01" / "T01"
    server = make_server(synced, reports, port=0, author="dana")
    with running(server) as url:
        page_save(url, "S01/T01", {1: 200})
        before = (trial / "review.json").read_bytes()
        data = json.loads(get(f"{url}/api/trial/S01/T01"))
        page = get(f"{url}/review/S01/T01").decode()
        token = json.loads(page.split('type="application/json">')[1].split("</script>")[0])
        headers = {"Content-Type": "application/json", "Origin": url, TOKEN_HEADER: token["token"]}
        (saved,) = data["review"]["corrections"]
        saved = {**saved, "t_ns": int(saved["t_ns"]), "previous_t_ns": int(saved["previous_t_ns"])}
        from_automatic = {**saved, "t_ns": saved["t_ns"] + 50_000_000}
        for corrections, reason in (
            ([], "do not start with the 1 saved"),
            ([{**saved, "t_ns": saved["t_ns"] + 1}], "do not start with the 1 saved"),
            ([saved, from_automatic], "is not the time of transition 1 before it"),
        ):
            body = json.dumps({**data["review"], "corrections": corrections}).encode()
            request = urllib.request.Request(
                f"{url}/review/S01/T01", data=body, method="POST", headers=headers
            )
            try:
                urllib.request.urlopen(request, timeout=30)
                raise AssertionError("saved")
            except urllib.error.HTTPError as error:
                assert error.code == 400
                assert reason in json.loads(error.read())["error"]
    assert (trial / "review.json").read_bytes() == before
