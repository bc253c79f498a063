"""The review server: the QC report, a review page per trial, its data, frames and saves.

Standard library HTTP (`ThreadingHTTPServer`, `BaseHTTPRequestHandler`). Routes:

    GET  /                         -> the review queue (redirect to /queue)
    GET  /queue                    the queue page; GET /api/queue its JSON
    GET  /review/SXX/TYY           the review page of a trial; GET /api/trial/SXX/TYY its data
    GET  /frame/SXX/TYY/<n>.jpg?kind=rgb|depth   camera frame n (depth: colour map, mask outline)
    POST /review/SXX/TYY           save review.json (the contract's JSON; 409 on a stale version)
    GET  /reports/<path>           the QC report folder
    GET  /static/<file>            the page's own files (package data)

Nothing outside the synced and reports folders is served or written: trial names must be
canonical (S01/T01), report paths are decoded until stable, refused with any `..`, and resolved
(symlinks included) inside the folder. Bound to another address than 127.0.0.1 (or localhost,
::1), every write needs the token printed at start (header X-Walkit-Token).
"""

from __future__ import annotations

import contextlib
import json
import mimetypes
import re
import secrets
import socket
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any, Final
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np
import pandas as pd

from walkit_data.contracts import (
    CLASS_NAMES,
    CONTACT_COLUMNS,
    FRAMES_FILE,
    LABELS_FILE,
    TRANSITIONS_FILE,
)
from walkit_data.errors import WalkitError
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.palette import palette_json
from walkit_data.review.corrections import (
    Review,
    ReviewError,
    StaleReviewError,
    parse_review,
    read_review,
    review_payload,
    save_review,
)
from walkit_data.review.frames import FrameError, FrameKind, FrameStore
from walkit_data.review.traces import pelvis_yaw_rate
from walkit_data.sync.files import read_checked_parquet, read_synced_index

TOKEN_HEADER: Final = "X-Walkit-Token"
LOCAL_HOSTS: Final = frozenset({"127.0.0.1", "localhost", "::1"})
MAX_BODY_BYTES: Final = 1024 * 1024
STATIC_FILES: Final = frozenset({"review.html", "queue.html", "review.js", "review.css"})
QC_FILE: Final = "qc.json"
VERDICT_ORDER: Final = {"FAIL": 0, "WARN": 1, "PASS": 2}
_SUBJECT: Final = re.compile(r"S\d{2,}")
_TRIAL: Final = re.compile(r"T\d{2,}")
_FRAME: Final = re.compile(r"(\d{1,9})\.jpg")
_LABEL_STREAMS: Final = {"joy": "label_joy", "vel": "label_vel", "xsens": "label_xsens"}
_SIGNALS: Final = ("v_ref", "w_ref", "v_odom", "w_odom")
_BAND_COLUMNS: Final = ("t_lo_ns", "t_hi_ns", "confidence")


class RequestError(WalkitError):
    """A request the server refuses; `status` is the HTTP status it answers with."""

    def __init__(self, status: HTTPStatus, reason: str) -> None:
        self.status = status
        super().__init__(reason)


def needs_token(host: str) -> bool:
    """Whether writes need the token: any address but the default loopback ones (even another
    127.x address: the person chose to bind elsewhere, the server does not guess why)."""
    return host not in LOCAL_HOSTS


def decode_path(raw: str) -> list[str]:
    """The segments of a URL path, percent-decoded until stable (double encoding included).

    Raises:
        RequestError: 400 for a `..` or `.` segment, a backslash or a NUL in any decoding.
    """
    text = urlsplit(raw).path
    for _ in range(4):
        decoded = unquote(text)
        if decoded == text:
            break
        text = decoded
    else:
        raise RequestError(HTTPStatus.BAD_REQUEST, "path encoded too many times")
    if "\\" in text or "\x00" in text:
        raise RequestError(HTTPStatus.BAD_REQUEST, "path holds a backslash or NUL")
    segments = [segment for segment in text.split("/") if segment]
    if any(segment in {".", ".."} for segment in segments):
        raise RequestError(HTTPStatus.BAD_REQUEST, "path leaves its folder ('..')")
    return segments


def inside(folder: Path, segments: list[str]) -> Path:
    """`folder/segments...` resolved, when it stays inside `folder` (symlinks followed).

    Raises:
        RequestError: 403 when the resolved path is outside `folder`.
    """
    root = folder.resolve()
    target = root.joinpath(*segments).resolve()
    if target != root and not target.is_relative_to(root):
        raise RequestError(HTTPStatus.FORBIDDEN, "path resolves outside the served folder")
    return target


def big_ints(payload: dict[str, Any]) -> dict[str, Any]:
    """A review payload with its nanosecond times as strings (JavaScript numbers lose them)."""
    corrections = [
        {**item, "t_ns": str(item["t_ns"]), "previous_t_ns": str(item["previous_t_ns"])}
        for item in payload["corrections"]
    ]
    return {**payload, "corrections": corrections}


def _ints(values: Any) -> list[int]:
    return [int(value) for value in np.asarray(values, dtype=np.int64)]


def _floats(values: Any) -> list[float | None]:
    array = np.asarray(values, dtype=np.float64)
    return [None if not np.isfinite(value) else round(float(value), 5) for value in array]


@dataclass
class ReviewSite:
    """What the server serves: the folders, the token and the frame cache."""

    synced: Path
    reports: Path | None
    token: str | None = None
    author: str = "reviewer"
    frames: FrameStore = field(default_factory=FrameStore)

    def trial_dir(self, subject: str, trial: str) -> Path:
        """The synced folder of a canonically named trial that exists.

        Raises:
            RequestError: 400 for a malformed name, 404 when it is not a synced trial.
        """
        if not _SUBJECT.fullmatch(subject) or not _TRIAL.fullmatch(trial):
            raise RequestError(HTTPStatus.BAD_REQUEST, f"not a trial name: {subject}/{trial}")
        path = inside(self.synced, [subject, trial])
        if not (path / FRAMES_FILE).is_file():
            raise RequestError(HTTPStatus.NOT_FOUND, f"{subject}/{trial} is not a synced trial")
        return path

    def qc_trials(self) -> dict[str, dict[str, Any]]:
        """The QC report's per-trial records by "SXX/TYY" (empty without a report)."""
        if self.reports is None:
            return {}
        path = self.reports / QC_FILE
        try:
            payload = json.loads(path.read_text(encoding="utf-8"))
            records = payload["trials"]
            return {f"{r['subject']}/{r['trial']}": r for r in records if isinstance(r, dict)}
        except FileNotFoundError:
            return {}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise WalkitError(f"not a QC report: {exc}", path=path) from exc

    def queue(self) -> list[dict[str, Any]]:
        """Labelled trials in review order: FAIL, WARN, then the widest uncertainty first."""
        qc = self.qc_trials()
        rows: list[dict[str, Any]] = []
        for listed in read_synced_index(self.synced):
            transitions_path = listed.path / TRANSITIONS_FILE
            if listed.status != "ok" or not transitions_path.is_file():
                continue
            width_ms = _widest_band_ms(transitions_path)
            review, problem = None, ""
            try:
                review = read_review(listed.path)
            except ReviewError as exc:
                problem = exc.one_line()
            record = qc.get(listed.name, {})
            verdict = str(record.get("verdict", "")) or "-"
            rows.append(
                {
                    "trial": listed.name,
                    "circuit": listed.circuit,
                    "verdict": verdict,
                    "widest_uncertainty_ms": width_ms,
                    "review_status": review.status if review else None,
                    "corrections": len(review.corrections) if review else 0,
                    "review_problem": problem,
                    "report_page": f"/reports/{record['page']}" if record.get("page") else None,
                }
            )
        rows.sort(
            key=lambda row: (
                VERDICT_ORDER.get(str(row["verdict"]), 3),
                -float(row["widest_uncertainty_ms"] or 0.0),
                str(row["trial"]),
            )
        )
        return rows

    def trial_data(self, subject: str, trial: str) -> dict[str, Any]:
        """The page's data of a trial; times relative to `t0_ns` (sent as a string)."""
        trial_dir = self.trial_dir(subject, trial)
        name = f"{subject}/{trial}"
        frames = _read(trial_dir / FRAMES_FILE, name)
        t0 = int(frames["t_ns"].iloc[0]) if len(frames) else 0
        relative = _ints(frames["t_ns"]) if len(frames) else []
        relative = [value - t0 for value in relative]
        labels: dict[str, list[int]] = {}
        labels_path = trial_dir / LABELS_FILE
        if labels_path.is_file():
            table = read_labels(trial_dir, ()).set_index("frame_index")
            table = table.reindex(frames["frame_index"])
            for stream, column in {**_LABEL_STREAMS, "final": "label"}.items():
                if column in table:
                    labels[stream] = _ints(table[column].fillna(-1))
        transitions: dict[str, list[dict[str, Any]]] = {}
        transitions_path = trial_dir / TRANSITIONS_FILE
        if transitions_path.is_file():
            streams = read_transitions(trial_dir, ())
            for stream_name, group in streams.groupby("stream", sort=False):
                records = group.sort_values("index").to_dict("records")
                transitions[str(stream_name)] = [_transition(dict(row), t0) for row in records]
        try:
            review = read_review(trial_dir)
        except ReviewError as exc:
            raise RequestError(HTTPStatus.CONFLICT, exc.one_line()) from exc
        review = review or Review(status="pending", note="", corrections=(), version=0)
        return {
            "trial": name,
            "t0_ns": str(t0),
            "t_ns": relative,
            "frame_index": _ints(frames["frame_index"]),
            "classes": list(CLASS_NAMES),
            "labels": labels,
            "transitions": transitions,
            "contacts": {c: _ints(frames[c]) for c in CONTACT_COLUMNS if c in frames},
            "signals": {s: _floats(frames[s]) for s in _SIGNALS if s in frames},
            "yaw_rate": pelvis_yaw_rate(trial_dir, name, _ints(frames["t_ns"])),
            "palette": palette_json(),
            "review": big_ints(review_payload(review)),
            "author": self.author,
            "token_required": self.token is not None,
            "verdict": self.qc_trials().get(name, {}).get("verdict", "-"),
        }

    def save(self, subject: str, trial: str, body: bytes) -> dict[str, Any]:
        """Check a posted review against the contract and the trial, then save it.

        Raises:
            RequestError: 400 for another shape or a correction that does not name a final
                transition; 409 on a stale version.
        """
        trial_dir = self.trial_dir(subject, trial)
        try:
            payload = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"request body is not JSON: {exc}") from exc
        try:
            review = parse_review(payload, source="request body")
        except ReviewError as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, exc.one_line()) from exc
        _check_against_final(review, trial_dir, f"{subject}/{trial}")
        try:
            saved = save_review(trial_dir, review, expected_version=review.version)
        except StaleReviewError as exc:
            raise RequestError(HTTPStatus.CONFLICT, exc.one_line()) from exc
        except ReviewError as exc:
            raise RequestError(HTTPStatus.INTERNAL_SERVER_ERROR, exc.one_line()) from exc
        return big_ints(review_payload(saved))


def _read(path: Path, trial: str) -> pd.DataFrame:
    return read_checked_parquet(path, (), trial)  # sync's reader: names the file and trial


def _transition(row: dict[Any, Any], t0: int) -> dict[str, Any]:
    item: dict[str, Any] = {
        "index": int(row["index"]),
        "from_label": int(row["from_label"]),
        "to_label": int(row["to_label"]),
        "t_ns": int(row["t_ns"]) - t0,
        "t_abs_ns": str(int(row["t_ns"])),
        "origin": str(row.get("origin", "")),
    }
    for column in _BAND_COLUMNS:
        value = row.get(column)
        if value is not None and not pd.isna(value):
            item[column] = float(value) if column == "confidence" else int(value) - t0
    return item


def _widest_band_ms(path: Path) -> float | None:
    try:
        table = pd.read_parquet(path)
    except (OSError, ValueError):
        return None
    if not {"t_lo_ns", "t_hi_ns"} <= set(table.columns):
        return None
    final = table[table["stream"] == "final"]
    widths = (final["t_hi_ns"] - final["t_lo_ns"]).dropna()
    return round(float(widths.max()) / 1e6, 1) if len(widths) else None


def _check_against_final(review: Review, trial_dir: Path, name: str) -> None:
    """Every correction names a transition of the final stream by its index and labels."""
    if not review.corrections:
        return
    table = read_transitions(trial_dir, ())
    final = table[table["stream"] == "final"]
    by_index = {int(row["index"]): row for row in final.to_dict("records")}
    seen: set[int] = set()
    for number, correction in enumerate(review.corrections):
        where = f"corrections[{number}]"
        row = by_index.get(correction.index)
        if row is None:
            raise RequestError(
                HTTPStatus.BAD_REQUEST,
                f"{where}: the final stream of {name} has no transition {correction.index}",
            )
        if (int(row["from_label"]), int(row["to_label"])) != (
            correction.from_label,
            correction.to_label,
        ):
            raise RequestError(
                HTTPStatus.BAD_REQUEST,
                f"{where}: transition {correction.index} of {name} is "
                f"{row['from_label']}->{row['to_label']}, not "
                f"{correction.from_label}->{correction.to_label}",
            )
        if correction.index in seen:
            raise RequestError(
                HTTPStatus.BAD_REQUEST, f"{where}: transition {correction.index} corrected twice"
            )
        seen.add(correction.index)


def static_file(name: str) -> bytes:
    """One of the page's package files."""
    return resources.files("walkit_data.review").joinpath("static", name).read_bytes()


class ReviewHandler(BaseHTTPRequestHandler):
    """Routes one request of the review server."""

    server: ReviewHTTPServer
    protocol_version = "HTTP/1.1"

    def setup(self) -> None:
        super().setup()
        # Headers and body leave in two writes: with Nagle's algorithm the body's last segment
        # waits for the client's delayed ACK of the headers (~40 ms a frame on keep-alive).
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def log_message(self, format: str, *args: Any) -> None:
        if self.server.verbose:
            super().log_message(format, *args)

    def do_GET(self) -> None:
        with self._answering():
            self._get(decode_path(self.path))

    def do_POST(self) -> None:
        with self._answering():
            self._post(decode_path(self.path))

    @contextlib.contextmanager
    def _answering(self) -> Iterator[None]:
        try:
            yield
        except RequestError as exc:
            self._send_json({"error": exc.reason}, exc.status)
        except (FrameError, WalkitError) as exc:
            self._send_json({"error": exc.one_line()}, HTTPStatus.INTERNAL_SERVER_ERROR)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went on to the next frame

    def _get(self, segments: list[str]) -> None:
        site = self.server.site
        match segments:
            case []:
                self.send_response(HTTPStatus.FOUND)
                self.send_header("Location", "/queue")
                self.send_header("Content-Length", "0")
                self.end_headers()
            case ["queue"]:
                self._send(static_file("queue.html"), "text/html; charset=utf-8")
            case ["api", "queue"]:
                self._send_json({"trials": site.queue()})
            case ["review", subject, trial]:
                site.trial_dir(subject, trial)
                self._send(static_file("review.html"), "text/html; charset=utf-8")
            case ["api", "trial", subject, trial]:
                self._send_json(site.trial_data(subject, trial))
            case ["frame", subject, trial, frame]:
                self._frame(subject, trial, frame)
            case ["static", name] if name in STATIC_FILES:
                kind = mimetypes.guess_type(name)[0] or "application/octet-stream"
                self._send(static_file(name), kind, cache=True)
            case ["reports", *rest] if site.reports is not None:
                self._report_file(site.reports, rest)
            case _:
                raise RequestError(HTTPStatus.NOT_FOUND, f"nothing at /{'/'.join(segments)}")

    def _frame(self, subject: str, trial: str, frame: str) -> None:
        site = self.server.site
        trial_dir = site.trial_dir(subject, trial)
        match = _FRAME.fullmatch(frame)
        query = parse_qs(urlsplit(self.path).query)
        kind_text = query.get("kind", ["rgb"])[0]
        if match is None or kind_text not in set(FrameKind):
            raise RequestError(
                HTTPStatus.BAD_REQUEST, "expected /frame/SXX/TYY/<n>.jpg?kind=rgb|depth"
            )
        try:
            data = site.frames.jpeg(
                trial_dir, f"{subject}/{trial}", int(match.group(1)), FrameKind(kind_text)
            )
        except FrameError as exc:
            status = (
                HTTPStatus.NOT_FOUND
                if "outside the trial" in exc.reason
                else HTTPStatus.INTERNAL_SERVER_ERROR
            )
            raise RequestError(status, exc.one_line()) from exc
        self._send(data, "image/jpeg", cache=True)

    def _report_file(self, reports: Path, rest: list[str]) -> None:
        path = inside(reports, rest or ["index.html"])
        if path.is_dir():
            path = path / "index.html"
        if not path.is_file():
            raise RequestError(HTTPStatus.NOT_FOUND, f"no report file /reports/{'/'.join(rest)}")
        kind = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        self._send(path.read_bytes(), kind)

    def _post(self, segments: list[str]) -> None:
        site = self.server.site
        if site.token is not None and not secrets.compare_digest(
            self.headers.get(TOKEN_HEADER, ""), site.token
        ):
            raise RequestError(
                HTTPStatus.FORBIDDEN, f"this server needs its token ({TOKEN_HEADER})"
            )
        match segments:
            case ["review", subject, trial]:
                length = int(self.headers.get("Content-Length") or 0)
                if not 0 < length <= MAX_BODY_BYTES:
                    raise RequestError(HTTPStatus.BAD_REQUEST, "expected a JSON body up to 1 MiB")
                self._send_json(site.save(subject, trial, self.rfile.read(length)))
            case _:
                raise RequestError(
                    HTTPStatus.NOT_FOUND, f"nothing to post at /{'/'.join(segments)}"
                )

    def _send_json(self, payload: dict[str, Any], status: HTTPStatus = HTTPStatus.OK) -> None:
        self._send(json.dumps(payload).encode("utf-8"), "application/json", status=status)

    def _send(
        self, data: bytes, kind: str, *, status: HTTPStatus = HTTPStatus.OK, cache: bool = False
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(data)


class ReviewHTTPServer(ThreadingHTTPServer):
    """The threading server with the site it serves."""

    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:
        # A browser that drops a keep-alive connection (a reload cancels the page's frame
        # prefetches) is no error; anything else still prints its traceback.
        if isinstance(sys.exc_info()[1], ConnectionError):
            return
        super().handle_error(request, client_address)

    def __init__(
        self, address: tuple[str, int], site: ReviewSite, *, verbose: bool = False
    ) -> None:
        self.site = site
        self.verbose = verbose
        super().__init__(address, ReviewHandler)


def make_server(
    synced: Path,
    reports: Path | None,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    verbose: bool = False,
) -> ReviewHTTPServer:
    """A review server bound to host:port (port 0: a free one), not yet serving.

    Off loopback, a random token guards every write (`server.site.token`).
    """
    token = secrets.token_urlsafe(16) if needs_token(host) else None
    site = ReviewSite(synced=synced, reports=reports, token=token)
    return ReviewHTTPServer((host, port), site, verbose=verbose)


@contextlib.contextmanager
def running(server: ReviewHTTPServer) -> Iterator[str]:
    """Serve in a background thread; yields the base URL, shuts down on exit."""
    thread = threading.Thread(target=server.serve_forever, name="walkit-review", daemon=True)
    thread.start()
    host, port = server.server_address[:2]
    try:
        yield f"http://{host!s}:{port}"
    finally:
        server.shutdown()
        server.server_close()
        server.site.frames.close()
        thread.join(timeout=5)
