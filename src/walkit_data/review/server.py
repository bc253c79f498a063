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
(symlinks included) inside the folder.

Safe by default (another web page in the same browser must not write a review, nor read the
camera off loopback). Every run has a random token; the server's own HTML pages carry it in
`<script id="walkit-config" type="application/json">{"token": ...}</script>`, which only a page
of this origin can read. A write needs `Content-Type: application/json`, an `Origin` equal to
`http://<Host>`, and the token in `X-Walkit-Token`. Bound to a loopback address, the `Host` of
every request must name it (a DNS-rebound name is refused) and reads need no token; bound to
any other address, every read needs the token too: the `?token=` of the address printed at start
(which sets a SameSite=Strict cookie, so images load), the cookie, or the header. A body above
`MAX_BODY_BYTES`, a chunked body, a GET with a body or a malformed Content-Length is refused
and the connection closed, its unread bytes drained and never parsed as a request.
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
import time
import traceback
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
from walkit_data.formats import reports as qc_report
from walkit_data.formats.reports import QcTrial
from walkit_data.formats.review import (
    Correction,
    HistoryRewriteError,
    Review,
    ReviewError,
    StaleReviewError,
    parse_review,
    read_review,
    review_payload,
    save_review,
    unchained,
    user_name,
)
from walkit_data.labelling.files import read_labels, read_transitions
from walkit_data.labelling.sources import LabelSource
from walkit_data.palette import palette_json
from walkit_data.review.frames import FrameError, FrameKind, FrameStore
from walkit_data.review.traces import pelvis_yaw_rate
from walkit_data.sync.files import SyncedFileError, read_checked_parquet, read_synced_index

TOKEN_HEADER: Final = "X-Walkit-Token"
TOKEN_QUERY: Final = "token"
CONFIG_ID: Final = "walkit-config"  # the page's <script type="application/json"> with the token
LOCAL_HOSTS: Final = frozenset({"127.0.0.1", "localhost", "::1"})
MAX_BODY_BYTES: Final = 1024 * 1024
JSON_TYPE: Final = "application/json"
REQUEST_TIMEOUT_S: Final = 60.0  # a client silent this long mid-request is dropped
LINGER_S: Final = 2.0  # after refusing a body: how long its bytes are drained (never parsed)
LINGER_BYTES: Final = 16 * 1024 * 1024
STATIC_FILES: Final = frozenset({"review.html", "queue.html", "review.js", "review.css"})
QC_FILE: Final = qc_report.QC_FILE
# The queue's order: what a person should look at first; trials a person decided on last.
STATE_ORDER: Final = {"FAIL": 0, "WARN": 1, "PASS": 2, "-": 3, "REVIEWED": 4, "REJECTED": 5}
REVIEW_STATES: Final = {"accepted": "REVIEWED", "rejected": "REJECTED"}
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
    """Whether reads need the token too: any address but the default loopback ones (even
    another 127.x address: the person chose to bind elsewhere, the server does not guess why).
    Writes always need it."""
    return host not in LOCAL_HOSTS


def local_host_names(port: int) -> frozenset[str]:
    """The Host headers a loopback server answers (lower case): its names with its port."""
    names = {"127.0.0.1", "localhost", "[::1]"}
    with_port = {f"{name}:{port}" for name in names}
    return frozenset(with_port | (names if port == 80 else set()))


def content_length(values: list[str] | None, *, limit: int) -> int:
    """The body length a request declares (0 without a Content-Length).

    Raises:
        RequestError: 400 for a value that is not a plain decimal integer or two different
            values; 413 above `limit`.
    """
    if not values:
        return 0
    distinct = {value.strip() for value in values}
    if len(distinct) != 1:
        raise RequestError(HTTPStatus.BAD_REQUEST, "two different Content-Length headers")
    text = distinct.pop()
    if not (text.isascii() and text.isdigit()) or len(text) > 18:
        raise RequestError(
            HTTPStatus.BAD_REQUEST, f"Content-Length {text[:40]!r} is not a byte count"
        )
    length = int(text)
    if length > limit:
        raise RequestError(
            HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
            f"request body of {length} bytes is over the limit of {limit} bytes",
        )
    return length


def page_with_config(html: bytes, token: str) -> bytes:
    """An HTML page of the server with its configuration (the token) as a JSON data block."""
    config = json.dumps({"token": token}).replace("<", "\\u003c")
    block = f'<script id="{CONFIG_ID}" type="application/json">{config}</script>\n'
    text = html.decode("utf-8")
    at = text.find("</head>")
    at = at if at >= 0 else 0
    return (text[:at] + block + text[at:]).encode("utf-8")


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
    author: str
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    tokened_reads: bool = False  # off loopback: every read needs the token too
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

    def qc_trials(self) -> dict[str, QcTrial]:
        """The QC report's per-trial records by "SXX/TYY" (empty without a report)."""
        if self.reports is None or not (self.reports / QC_FILE).is_file():
            return {}
        try:
            return qc_report.load(self.reports).by_trial()
        except qc_report.FormatError as exc:
            raise WalkitError(f"not a QC report: {exc.reason}", path=exc.path) from exc

    def queue(self) -> list[dict[str, Any]]:
        """Labelled trials in review order: FAIL, WARN, PASS, each with the widest
        uncertainty first; then the trials a person decided on (REVIEWED, REJECTED)."""
        qc = self.qc_trials()
        rows: list[dict[str, Any]] = []
        for listed in read_synced_index(self.synced):
            transitions_path = listed.path / TRANSITIONS_FILE
            if listed.status != "ok" or not transitions_path.is_file():
                continue
            width_ms = _widest_band_ms(listed.path)
            review, problem = None, ""
            try:
                review = read_review(listed.path)
            except ReviewError as exc:
                problem = exc.one_line()
            record = qc.get(listed.name)
            verdict = (None if record is None else record.verdict) or "-"
            rows.append(
                {
                    "trial": listed.name,
                    "circuit": listed.circuit,
                    "verdict": verdict,
                    "state": review_state(review, verdict),
                    "widest_uncertainty_ms": width_ms,
                    "review_status": review.status if review else None,
                    "corrections": len(review.corrections) if review else 0,
                    "review_problem": problem,
                    "report_page": f"/reports/{record.page}" if record and record.page else None,
                }
            )
        rows.sort(
            key=lambda row: (
                STATE_ORDER.get(str(row["state"]), STATE_ORDER["-"]),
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
        record = self.qc_trials().get(name)
        verdict = "-" if record is None or record.verdict is None else record.verdict
        # The labelling rules' time of each final transition: before its first correction
        # (transitions.parquet holds the corrected time once label-qc applied it).
        first_previous: dict[int, int] = {}
        for correction in review.corrections:
            first_previous.setdefault(correction.index, correction.previous_t_ns)
        for item in transitions.get("final", []):
            automatic = first_previous.get(item["index"])
            item["automatic_t_ns"] = item["t_ns"] if automatic is None else automatic - t0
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
            "verdict": verdict,
            "state": review_state(review if review.version else None, verdict),
        }

    def save(self, subject: str, trial: str, body: bytes) -> dict[str, Any]:
        """Check a posted review against the contract, the saved history and the trial, then
        save it.

        The page posts the whole review.json it holds: the corrections it loaded, unchanged and
        in order, then its new ones (appended; several of one transition are a chain, each
        `previous_t_ns` the time before it).

        Raises:
            RequestError: 409 on a stale version (or a review.json on disk that is not
                readable); 400 for another shape, a saved correction changed or dropped, a new
                one that names no final transition or breaks the chain of its transition.
        """
        trial_dir = self.trial_dir(subject, trial)
        name = f"{subject}/{trial}"
        try:
            payload = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"request body is not JSON: {exc}") from exc
        try:
            review = parse_review(payload, source="request body")
        except ReviewError as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, exc.one_line()) from exc
        try:
            current = read_review(trial_dir)
        except ReviewError as exc:
            raise RequestError(HTTPStatus.CONFLICT, exc.one_line()) from exc
        # Checked here for the messages; save_review checks version and history again under
        # the file's lock, so a save in between is still refused.
        on_disk = current.version if current is not None else 0
        if review.version != on_disk:
            raise RequestError(
                HTTPStatus.CONFLICT,
                f"stale save: the review of {name} is at version {on_disk}, this change was "
                f"made from version {review.version}; reload and make it again",
            )
        saved = current.corrections if current is not None else ()
        if review.corrections[: len(saved)] != saved:
            raise RequestError(
                HTTPStatus.BAD_REQUEST,
                f"the corrections posted for {name} do not start with the {len(saved)} saved "
                "ones: saved corrections are never changed or removed, only new ones appended",
            )
        new = review.corrections[len(saved) :]
        final = _final_by_index(trial_dir) if new else {}
        _check_against_final(new, len(saved), final, name)
        broken = unchained(saved, new, {index: row[2] for index, row in final.items()})
        if broken is not None:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"request body: {broken}")
        try:
            written = save_review(trial_dir, review, expected_version=review.version)
        except (StaleReviewError, HistoryRewriteError) as exc:
            raise RequestError(HTTPStatus.CONFLICT, exc.one_line()) from exc
        except ReviewError as exc:
            raise RequestError(HTTPStatus.INTERNAL_SERVER_ERROR, exc.one_line()) from exc
        return big_ints(review_payload(written))


def review_state(review: Review | None, verdict: str) -> str:
    """REVIEWED or REJECTED when a person decided on the trial, else the QC verdict."""
    return REVIEW_STATES.get(review.status, verdict) if review is not None else verdict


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


def _widest_band_ms(trial_dir: Path) -> float | None:
    """The widest uncertainty band of the final transitions; a person's (`manual`, ±1 frame)
    is no doubt and does not count. None when transitions.parquet cannot be read (the trial's
    page says why)."""
    try:
        table = read_transitions(trial_dir, ("stream",))
    except SyncedFileError:
        return None
    if not {"t_lo_ns", "t_hi_ns"} <= set(table.columns):
        return None
    final = table[table["stream"] == "final"]
    if "origin" in final.columns:
        final = final[final["origin"] != LabelSource.MANUAL]
    widths = (final["t_hi_ns"] - final["t_lo_ns"]).dropna()
    return round(float(widths.max()) / 1e6, 1) if len(widths) else None


def _final_by_index(trial_dir: Path) -> dict[int, tuple[int, int, int]]:
    """The final stream of transitions.parquet: index -> (from_label, to_label, t_ns)."""
    table = read_transitions(trial_dir, ())
    final = table[table["stream"] == "final"]
    return {
        int(row["index"]): (int(row["from_label"]), int(row["to_label"]), int(row["t_ns"]))
        for row in final.to_dict("records")
    }


def _check_against_final(
    new: tuple[Correction, ...], first: int, final: dict[int, tuple[int, int, int]], name: str
) -> None:
    """Every new correction names a transition of the final stream by its index and labels."""
    for number, correction in enumerate(new, start=first):
        where = f"corrections[{number}]"
        row = final.get(correction.index)
        if row is None:
            raise RequestError(
                HTTPStatus.BAD_REQUEST,
                f"{where}: the final stream of {name} has no transition {correction.index}",
            )
        if row[:2] != (correction.from_label, correction.to_label):
            raise RequestError(
                HTTPStatus.BAD_REQUEST,
                f"{where}: transition {correction.index} of {name} is "
                f"{row[0]}->{row[1]}, not {correction.from_label}->{correction.to_label}",
            )


def static_file(name: str) -> bytes:
    """One of the page's package files."""
    return resources.files("walkit_data.review").joinpath("static", name).read_bytes()


class ReviewHandler(BaseHTTPRequestHandler):
    """Routes one request of the review server, after its safety checks."""

    server: ReviewHTTPServer
    protocol_version = "HTTP/1.1"
    timeout = REQUEST_TIMEOUT_S

    def setup(self) -> None:
        super().setup()
        # Headers and body are two writes: without Nagle's wait the body does not sit behind
        # the client's delayed ACK (40 ms per frame on a kept-alive connection).
        with contextlib.suppress(OSError):
            self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._unread = 0  # body bytes declared and not read: never parsed as a request
        self._linger = False
        self._set_cookie = False

    def log_message(self, format: str, *args: Any) -> None:
        if self.server.verbose:
            super().log_message(format, *args)

    def do_GET(self) -> None:
        with self._answering():
            self._check_request(write=False)
            self._get(decode_path(self.path))

    def do_POST(self) -> None:
        with self._answering():
            self._check_request(write=True)
            self._post(decode_path(self.path))

    @contextlib.contextmanager
    def _answering(self) -> Iterator[None]:
        try:
            yield
        except RequestError as exc:
            self._refuse(exc.status, exc.reason)
        except (FrameError, WalkitError) as exc:
            self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, exc.one_line())
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True  # the browser went on to the next frame
        except Exception as exc:  # one line to the page; the traceback only with --verbose
            if self.server.verbose:
                traceback.print_exc(file=sys.stderr)
            self._refuse(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(exc).__name__}: {exc}")

    def _refuse(self, status: HTTPStatus, reason: str) -> None:
        """Answer an error and close the connection; a body not read is drained, not parsed."""
        self.close_connection = True
        self._linger = self._unread > 0
        with contextlib.suppress(OSError):
            self._send_json({"error": reason}, status)

    def finish(self) -> None:
        super().finish()
        if self._linger:  # read and drop what the client still sends, then close
            with contextlib.suppress(OSError):
                self.connection.shutdown(socket.SHUT_WR)
                self.connection.settimeout(LINGER_S)
                deadline = time.monotonic() + LINGER_S
                dropped = 0
                while dropped < LINGER_BYTES and time.monotonic() < deadline:
                    chunk = self.connection.recv(65536)
                    if not chunk:
                        break
                    dropped += len(chunk)

    # ---- the checks every request passes ------------------------------------------------

    def _check_request(self, *, write: bool) -> None:
        """Framing, Host, then (writes) type, Origin and token, or (reads off loopback) token.

        Raises:
            RequestError: 400 malformed framing or Host; 403 wrong Host, Origin or token; 411 a
                write without a body; 413 a body over the limit; 415 not JSON.
        """
        self._unread, self._set_cookie = 0, False
        if self.headers.get_all("Transfer-Encoding"):
            self._unread = 1  # unknown length: whatever follows is drained
            raise RequestError(
                HTTPStatus.BAD_REQUEST, "Transfer-Encoding is not accepted: send Content-Length"
            )
        try:
            length = content_length(self.headers.get_all("Content-Length"), limit=MAX_BODY_BYTES)
        except RequestError:
            self._unread = 1
            raise
        self._unread = length
        if length and not write:
            raise RequestError(HTTPStatus.BAD_REQUEST, "a GET request carries no body")
        host = self._host()
        site = self.server.site
        if write:
            self._check_write(host, length)
        elif site.tokened_reads and not self._read_token_ok():
            raise RequestError(
                HTTPStatus.FORBIDDEN,
                "this server needs its token: open the address `walkit-data review` printed "
                f"(...?{TOKEN_QUERY}=...)",
            )

    def _host(self) -> str:
        hosts = self.headers.get_all("Host") or []
        if len(hosts) != 1 or not hosts[0].strip():
            raise RequestError(HTTPStatus.BAD_REQUEST, "expected one Host header")
        host = hosts[0].strip().lower()
        allowed = self.server.allowed_hosts
        if allowed is not None and host not in allowed:
            raise RequestError(
                HTTPStatus.FORBIDDEN,
                f"Host {host[:80]!r} is not this server (use {sorted(allowed)[0]})",
            )
        return host

    def _check_write(self, host: str, length: int) -> None:
        origin = (self.headers.get("Origin") or "").strip().lower()
        if origin != f"http://{host}":
            raise RequestError(
                HTTPStatus.FORBIDDEN,
                f"a write needs the Origin of this server's page (http://{host}), "
                f"not {origin or 'none'}",
            )
        fetch_site = self.headers.get("Sec-Fetch-Site")
        if fetch_site is not None and fetch_site.strip().lower() != "same-origin":
            raise RequestError(HTTPStatus.FORBIDDEN, f"a write from a {fetch_site} page")
        kind = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if kind != JSON_TYPE:
            raise RequestError(
                HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                f"a write needs Content-Type {JSON_TYPE}, not {kind or 'none'}",
            )
        if not secrets.compare_digest(
            self.headers.get(TOKEN_HEADER, "").encode(), self.server.site.token.encode()
        ):
            raise RequestError(
                HTTPStatus.FORBIDDEN,
                f"a write needs this run's token ({TOKEN_HEADER}, from the page's {CONFIG_ID})",
            )
        if length == 0:
            raise RequestError(HTTPStatus.LENGTH_REQUIRED, "expected a JSON body (Content-Length)")

    def _read_token_ok(self) -> bool:
        token = self.server.site.token.encode()
        offered = parse_qs(urlsplit(self.path).query).get(TOKEN_QUERY, [])
        if any(secrets.compare_digest(value.encode(), token) for value in offered):
            self._set_cookie = True  # the address printed at start: <img> loads need a cookie
            return True
        header = self.headers.get(TOKEN_HEADER)
        if header is not None and secrets.compare_digest(header.encode(), token):
            return True
        cookie = self._cookie(self.server.cookie_name)
        return cookie is not None and secrets.compare_digest(cookie.encode(), token)

    def _cookie(self, name: str) -> str | None:
        for header in self.headers.get_all("Cookie") or []:
            for part in header.split(";"):
                key, _, value = part.strip().partition("=")
                if key == name:
                    return value
        return None

    def _get(self, segments: list[str]) -> None:
        site = self.server.site
        match segments:
            case []:
                self._send(b"", "text/plain", status=HTTPStatus.FOUND, location="/queue")
            case ["queue"]:
                self._send_page("queue.html")
            case ["api", "queue"]:
                self._send_json({"trials": site.queue()})
            case ["review", subject, trial]:
                site.trial_dir(subject, trial)
                self._send_page("review.html")
            case ["api", "trial", subject, trial]:
                self._send_json(site.trial_data(subject, trial))
            case ["frame", subject, trial, frame]:
                self._frame(subject, trial, frame)
            case ["static", name] if name in STATIC_FILES and name.endswith(".html"):
                self._send_page(name)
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
        match segments:
            case ["review", subject, trial]:
                body = self._body()
                self._send_json(site.save(subject, trial, body))
            case _:
                raise RequestError(
                    HTTPStatus.NOT_FOUND, f"nothing to post at /{'/'.join(segments)}"
                )

    def _body(self) -> bytes:
        length = self._unread
        body = self.rfile.read(length)
        self._unread = 0
        if len(body) != length:
            raise RequestError(HTTPStatus.BAD_REQUEST, "the body ended before its Content-Length")
        return body

    def _send_page(self, name: str) -> None:
        """One of the server's HTML pages, with this run's token in its configuration."""
        page = page_with_config(static_file(name), self.server.site.token)
        self._send(page, "text/html; charset=utf-8")

    def _send_json(self, payload: dict[str, Any], status: HTTPStatus = HTTPStatus.OK) -> None:
        self._send(json.dumps(payload).encode("utf-8"), JSON_TYPE, status=status)

    def _send(
        self,
        data: bytes,
        kind: str,
        *,
        status: HTTPStatus = HTTPStatus.OK,
        cache: bool = False,
        location: str | None = None,
    ) -> None:
        self.send_response(status)
        if location is not None:
            self.send_header("Location", location)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        # No other page may frame these (a framed review page could be clicked into a save).
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Content-Security-Policy", "frame-ancestors 'none'")
        if self._set_cookie:
            self.send_header(
                "Set-Cookie",
                f"{self.server.cookie_name}={self.server.site.token}; Path=/; HttpOnly; "
                "SameSite=Strict",
            )
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(data)


class ReviewHTTPServer(ThreadingHTTPServer):
    """The threading server with the site it serves and the Host names it answers."""

    daemon_threads = True

    def __init__(
        self, address: tuple[str, int], site: ReviewSite, *, verbose: bool = False
    ) -> None:
        self.site = site
        self.verbose = verbose
        super().__init__(address, ReviewHandler)
        port = int(self.server_address[1])
        self.cookie_name = f"walkit-token-{port}"  # cookies ignore the port: one per server
        # On loopback only loopback names (a DNS-rebound name is another site); elsewhere the
        # name the person typed is unknown, and the token guards every request.
        self.allowed_hosts: frozenset[str] | None = (
            None if site.tokened_reads else local_host_names(port)
        )

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A request that failed outside the handler's own answers: one line, no traceback
        (the traceback with --verbose)."""
        error = sys.exc_info()[1]
        if self.verbose:
            super().handle_error(request, client_address)
        elif not isinstance(error, ConnectionError | TimeoutError):
            print(f"review: request from {client_address[0]} failed: {error}", file=sys.stderr)


def make_server(
    synced: Path,
    reports: Path | None,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    author: str | None = None,
    verbose: bool = False,
) -> ReviewHTTPServer:
    """A review server bound to host:port (port 0: a free one), not yet serving.

    Every run has a random token (`server.site.token`) that writes need; off loopback, reads
    need it too. `author` is who the page's corrections are by (default: the user's name from
    the environment).

    Raises:
        WalkitError: no `author` and the environment names no user.
    """
    author = author or user_name()
    if author is None:
        raise WalkitError("cannot tell who the reviewer is from the environment: pass an author")
    site = ReviewSite(
        synced=synced, reports=reports, author=author, tokened_reads=needs_token(host)
    )
    return ReviewHTTPServer((host, port), site, verbose=verbose)


def start_url(server: ReviewHTTPServer) -> str:
    """The address to open: the queue, with the token where reads need it."""
    host, port = server.server_address[:2]
    url = f"http://{host!s}:{port}/queue"
    return f"{url}?{TOKEN_QUERY}={server.site.token}" if server.site.tokened_reads else url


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
