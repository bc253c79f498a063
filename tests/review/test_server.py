"""The review server on a real socket: paths, schema, stale saves, the token, frames."""

from __future__ import annotations

import json
import shutil
import socket
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest

from shared_acquisition import Acquisition
from walkit_data.formats.review import read_review
from walkit_data.review.server import TOKEN_HEADER, decode_path, make_server, running


@contextmanager
def served(synced: Path, reports: Path | None, host: str = "127.0.0.1") -> Iterator[Any]:
    server = make_server(synced, reports, host=host, port=0, author="tester")
    with running(server) as url:
        yield url, server


def request(
    url: str, *, body: bytes | None = None, headers: dict[str, str] | None = None
) -> tuple[int, bytes]:
    req = urllib.request.Request(
        url, data=body, headers=headers or {}, method="POST" if body is not None else "GET"
    )
    try:
        with urllib.request.urlopen(req, timeout=30) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()


def raw_get(url: str, path: str) -> int:
    """GET with the path sent byte for byte (urllib would normalise nothing, but be explicit)."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n".encode())
        head = sock.recv(64).decode("latin-1")
    return int(head.split()[1])


def final_transitions(synced: Path) -> pd.DataFrame:
    table = pd.read_parquet(synced / "S01" / "T01" / "transitions.parquet")
    return table[table["stream"] == "final"].sort_values("index")


def review_body(synced: Path, *, version: int = 0, shift_ns: int = 200_000_000) -> dict[str, Any]:
    first = final_transitions(synced).iloc[0]
    return {
        "schema_version": 1,
        "status": "accepted",
        "note": "checked",
        "corrections": [
            {
                "index": int(first["index"]),
                "from_label": int(first["from_label"]),
                "to_label": int(first["to_label"]),
                "t_ns": int(first["t_ns"]) + shift_ns,
                "previous_t_ns": int(first["t_ns"]),
                "author": "tester",
                "at": "2026-12-18T12:00:00+00:00",
                "note": "foot leaves later",
            }
        ],
        "version": version,
    }


def page_headers(url: str, server: Any) -> dict[str, str]:
    """What the page's save sends: JSON, its own Origin, the run's token."""
    return {"Content-Type": "application/json", "Origin": url, TOKEN_HEADER: server.site.token}


def post_review(
    url: str,
    server: Any,
    payload: object,
    headers: dict[str, str] | None = None,
    trial: str = "S01/T01",
) -> tuple[int, bytes]:
    return request(
        f"{url}/review/{trial}",
        body=json.dumps(payload).encode(),
        headers={**page_headers(url, server), **(headers or {})},
    )


@pytest.mark.parametrize(
    "path",
    [
        "/reports/../synced/index.parquet",
        "/reports/%2e%2e/%2e%2e/etc/passwd",
        "/reports/%252e%252e/%252e%252e/etc/passwd",
        "/reports/..%2f..%2fetc%2fpasswd",
        "/reports/..%5c..%5cetc%5cpasswd",
        "/frame/S01/..%2f..%2fT01/0.jpg",
        "/api/trial/S01/%2e%2e",
    ],
)
def test_traversal_is_refused(one_trial_labelled: Acquisition, path: str) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (url, _):
        assert raw_get(url, path) in (400, 403)


def test_decode_path_catches_double_encoding() -> None:
    with pytest.raises(Exception, match=r"\.\."):
        decode_path("/reports/%252e%252e/x")
    assert decode_path("/reports/trials/S01_T01.html") == ["reports", "trials", "S01_T01.html"]


def test_symlink_out_of_reports_is_refused(one_trial_copy: Acquisition, tmp_path: Path) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    secret = tmp_path / "secret.txt"
    secret.write_text("not for the browser", encoding="utf-8")
    (reports / "leak.txt").symlink_to(secret)
    with served(synced, reports) as (url, _):
        status, body = request(f"{url}/reports/leak.txt")
        assert status == 403, body
        assert b"not for the browser" not in body
        status, body = request(f"{url}/reports/index.html")
        assert status == 200 and b"<html" in body.lower()


def test_trial_data_and_queue(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (url, _):
        status, body = request(f"{url}/api/trial/S01/T01")
        assert status == 200
        data = json.loads(body)
        frames = pd.read_parquet(synced / "S01" / "T01" / "frames.parquet")
        assert len(data["t_ns"]) == len(frames)
        assert int(data["t0_ns"]) == int(frames["t_ns"].iloc[0])
        final = final_transitions(synced)
        assert [t["index"] for t in data["transitions"]["final"]] == list(final["index"])
        assert int(data["transitions"]["final"][0]["t_abs_ns"]) == int(final["t_ns"].iloc[0])
        assert set(data["labels"]) == {"joy", "vel", "xsens", "final"}
        assert data["review"]["version"] == 0
        status, body = request(f"{url}/api/queue")
        queue = json.loads(body)["trials"]
        assert [row["trial"] for row in queue] == ["S01/T01"]
        assert queue[0]["verdict"] in ("PASS", "WARN", "FAIL")


def test_frames_are_jpegs_of_the_recording(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (url, server):
        status, rgb = request(f"{url}/frame/S01/T01/5.jpg?kind=rgb")
        assert status == 200
        image = cv2.imdecode(np.frombuffer(rgb, np.uint8), cv2.IMREAD_COLOR)
        width, height = one_trial_labelled.camera  # as simulate wrote it into acquisition.toml
        assert image.shape[:2] == (height, width)
        status, depth = request(f"{url}/frame/S01/T01/5.jpg?kind=depth")
        assert status == 200 and depth[:2] == b"\xff\xd8"
        assert request(f"{url}/frame/S01/T01/999999.jpg?kind=rgb")[0] == 404
        assert request(f"{url}/frame/S01/T01/5.jpg?kind=thermal")[0] == 400
        # the next frames were decoded in the background: served from the cache
        hits = server.site.frames.cache.hits
        for index in range(6, 12):
            assert request(f"{url}/frame/S01/T01/{index}.jpg?kind=rgb")[0] == 200
        assert server.site.frames.cache.hits - hits == 6


def test_save_then_stale_version_is_refused(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with served(synced, reports) as (url, server):
        status, body = post_review(url, server, review_body(synced))
        assert status == 200, body
        assert json.loads(body)["version"] == 1
        review = read_review(synced / "S01" / "T01")
        assert review is not None and review.version == 1
        assert review.corrections[0].note == "foot leaves later"
        before = (synced / "S01" / "T01" / "review.json").read_bytes()
        stale = review_body(synced, shift_ns=100_000_000)  # from version 0 again
        status, body = post_review(url, server, stale)
        assert status == 409
        assert "stale" in json.loads(body)["error"]
        assert (synced / "S01" / "T01" / "review.json").read_bytes() == before
        # From version 1: the saved correction kept, a second one of that transition appended.
        saved = review_body(synced)["corrections"][0]
        again = {**saved, "t_ns": saved["t_ns"] - 100_000_000, "previous_t_ns": saved["t_ns"]}
        newer = {**review_body(synced, version=1), "corrections": [saved, again]}
        status, body = post_review(url, server, newer)
        assert status == 200 and json.loads(body)["version"] == 2
    review = read_review(synced / "S01" / "T01")
    assert review is not None and len(review.corrections) == 2


@pytest.mark.parametrize(
    "change",
    [
        lambda p: p.pop("version"),
        lambda p: p.update(status="maybe"),
        lambda p: p.update(extra=1),
        lambda p: p["corrections"][0].update(t_ns="soon"),
        lambda p: p["corrections"][0].update(index=99),  # no such final transition
        lambda p: p["corrections"][0].update(to_label=(p["corrections"][0]["to_label"] + 1) % 4),
        lambda p: p.update(schema_version=2),
    ],
)
def test_other_shapes_are_refused(one_trial_copy: Acquisition, change: Any) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    payload = review_body(synced)
    change(payload)
    with served(synced, reports) as (url, server):
        status, body = post_review(url, server, payload)
        assert status == 400, body
        assert json.loads(body)["error"]
        status, _ = request(
            f"{url}/review/S01/T01", body=b"not json", headers=page_headers(url, server)
        )
        assert status == 400
    assert not (synced / "S01" / "T01" / "review.json").exists()


def test_off_loopback_every_read_needs_the_token(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with served(synced, reports, host="127.0.0.2") as (url, server):
        token = server.site.token
        for path in ("/api/trial/S01/T01", "/frame/S01/T01/0.jpg?kind=rgb", "/reports/qc.json"):
            assert request(f"{url}{path}")[0] == 403, path  # camera frames and qc.json too
            assert request(f"{url}{path}", headers={TOKEN_HEADER: "wrong"})[0] == 403, path
            assert request(f"{url}{path}", headers={TOKEN_HEADER: token})[0] == 200, path
        # The printed address carries the token; its answer sets a cookie for <img> loads.
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with opener.open(f"{url}/queue?token={token}", timeout=30) as response:
            page = response.read().decode()
            cookie = response.headers["Set-Cookie"]
        assert f'"token": "{token}"' in page  # the page's own config
        assert "SameSite=Strict" in cookie and "HttpOnly" in cookie
        with opener.open(f"{url}/frame/S01/T01/0.jpg?kind=rgb", timeout=30) as response:
            assert response.status == 200 and response.read()[:2] == b"\xff\xd8"
        assert post_review(url, server, review_body(synced), {TOKEN_HEADER: "wrong"})[0] == 403
        assert not (synced / "S01" / "T01" / "review.json").exists()
        status, body = post_review(url, server, review_body(synced))
        assert status == 200, body


def test_queue_orders_fail_warn_then_widest_uncertainty(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    source = synced / "S01" / "T01"
    # Four trials from one: verdicts and uncertainty bands written as label-qc would write them.
    plan = {"T01": ("PASS", 50), "T02": ("WARN", 100), "T03": ("PASS", 400), "T04": ("FAIL", 10)}
    index = pd.read_parquet(synced / "index.parquet")
    qc = json.loads((reports / "qc.json").read_text(encoding="utf-8"))
    template = qc["trials"][0]
    records = []
    for trial, (verdict, half_width_ms) in plan.items():
        folder = synced / "S01" / trial
        if trial != "T01":
            shutil.copytree(source, folder)
        table = pd.read_parquet(folder / "transitions.parquet")
        table["t_lo_ns"] = table["t_ns"] - half_width_ms * 1_000_000
        table["t_hi_ns"] = table["t_ns"] + half_width_ms * 1_000_000
        table.to_parquet(folder / "transitions.parquet")
        records.append({**template, "trial": trial, "verdict": verdict})
    index.loc[index["trial"].isin(list(plan)), "status"] = "ok"
    index.to_parquet(synced / "index.parquet")
    (reports / "qc.json").write_text(json.dumps({**qc, "trials": records}), encoding="utf-8")
    with served(synced, reports) as (url, server):
        assert post_review(url, server, review_body(synced), trial="S01/T04")[0] == 200
        rows = json.loads(request(f"{url}/api/queue")[1])["trials"]
    # T04 FAILed and was accepted: a person looked, it goes after every trial still to look at.
    assert [row["trial"] for row in rows] == ["S01/T02", "S01/T03", "S01/T01", "S01/T04"]
    assert rows[1]["widest_uncertainty_ms"] == 800.0
    assert {row["trial"]: row["state"] for row in rows} == {
        "S01/T04": "REVIEWED",
        "S01/T02": "WARN",
        "S01/T03": "PASS",
        "S01/T01": "PASS",
    }
    assert {row["trial"]: row["review_status"] for row in rows}["S01/T04"] == "accepted"
    assert {row["trial"]: row["verdict"] for row in rows}["S01/T04"] == "FAIL"
    assert {row["trial"]: row["review_status"] for row in rows}["S01/T03"] is None
