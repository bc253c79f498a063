"""The review server refuses what another web page, a rebound DNS name or a broken client sends:
each refusal forged by hand (http.client, raw sockets), never through the page."""

from __future__ import annotations

import contextlib
import http.client
import json
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from shared_acquisition import Acquisition
from walkit_data.review.server import (
    CONFIG_ID,
    MAX_BODY_BYTES,
    TOKEN_HEADER,
    make_server,
    running,
)

from .test_server import review_body

REVIEW = Path("S01") / "T01" / "review.json"


@contextmanager
def served(synced: Path, reports: Path | None) -> Iterator[tuple[str, int, Any]]:
    server = make_server(synced, reports, port=0, author="tester")
    with running(server):
        yield "127.0.0.1", int(server.server_address[1]), server


def post(
    host: str, port: int, body: bytes, headers: dict[str, str], path: str = "/review/S01/T01"
) -> tuple[int, dict[str, Any]]:
    """A POST with exactly these headers (http.client adds Host only when it is not given)."""
    connection = http.client.HTTPConnection(host, port, timeout=30)
    try:
        connection.putrequest("POST", path, skip_host="Host" in headers, skip_accept_encoding=True)
        for key, value in {**headers, "Content-Length": str(len(body))}.items():
            connection.putheader(key, value)
        connection.endheaders(body)
        response = connection.getresponse()
        return response.status, json.loads(response.read() or b"{}")
    finally:
        connection.close()


def page_headers(host: str, port: int, server: Any) -> dict[str, str]:
    return {
        "Host": f"{host}:{port}",
        "Origin": f"http://{host}:{port}",
        "Content-Type": "application/json",
        TOKEN_HEADER: server.site.token,
    }


def exchange(host: str, port: int, data: bytes) -> bytes:
    """Send raw bytes, read every byte the server answers until it closes the connection."""
    with socket.create_connection((host, port), timeout=30) as sock:
        # Refused and closed before the body was all sent is what the server should do.
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            sock.sendall(data)
        chunks = []
        try:
            while chunk := sock.recv(65536):
                chunks.append(chunk)
        except ConnectionResetError:
            pass
    return b"".join(chunks)


@pytest.mark.parametrize(
    ("change", "status", "reason"),
    [
        ({"Origin": "http://evil.example"}, 403, "Origin"),
        ({"Origin": "null"}, 403, "Origin"),
        ({"Origin": None}, 403, "Origin"),
        ({"Content-Type": "text/plain"}, 415, "Content-Type application/json"),
        ({"Content-Type": "application/x-www-form-urlencoded"}, 415, "Content-Type"),
        ({TOKEN_HEADER: None}, 403, "token"),
        ({TOKEN_HEADER: "guessed"}, 403, "token"),
        ({"Sec-Fetch-Site": "cross-site"}, 403, "cross-site"),
        # A DNS-rebound name: the page's Origin matches its Host, neither is this server.
        ({"Host": "evil.example:{port}", "Origin": "http://evil.example:{port}"}, 403, "Host"),
        ({"Host": "evil.example:{port}"}, 403, "Host"),
    ],
)
def test_forged_writes_are_refused(
    one_trial_copy: Acquisition, change: dict[str, str | None], status: int, reason: str
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with served(synced, reports) as (host, port, server):
        headers = page_headers(host, port, server)
        for key, value in change.items():
            if value is None:
                headers.pop(key)
            else:
                headers[key] = value.format(port=port)
        body = json.dumps(review_body(synced)).encode()
        got, answer = post(host, port, body, headers)
        assert (got, reason in answer["error"]) == (status, True), answer
        assert not (synced / REVIEW).exists()
        # The same request as the page sends it is saved.
        got, answer = post(host, port, body, page_headers(host, port, server))
        assert got == 200, answer
    assert (synced / REVIEW).is_file()


def test_reads_under_a_rebound_name_are_refused(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (host, port, _):
        for name, status in ((f"evil.example:{port}", 403), (f"localhost:{port}", 200)):
            connection = http.client.HTTPConnection(host, port, timeout=30)
            connection.putrequest("GET", "/api/trial/S01/T01", skip_host=True)
            connection.putheader("Host", name)
            connection.endheaders()
            assert connection.getresponse().status == status, name
            connection.close()


def test_the_pages_carry_the_token_and_refuse_frames(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (host, port, server):
        for path in ("/queue", "/review/S01/T01"):
            connection = http.client.HTTPConnection(host, port, timeout=30)
            connection.request("GET", path)
            response = connection.getresponse()
            page = response.read().decode()
            connection.close()
            assert response.getheader("X-Frame-Options") == "DENY"
            assert response.getheader("Cache-Control") == "no-store"
            config = page.split(f'<script id="{CONFIG_ID}" type="application/json">')[1]
            assert json.loads(config.split("</script>")[0]) == {"token": server.site.token}


def test_an_oversized_body_is_refused_and_what_it_hides_never_answered(
    one_trial_copy: Acquisition,
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with served(synced, reports) as (host, port, server):
        smuggled = f"GET /api/queue HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode()
        head = "".join(
            f"{key}: {value}\r\n"
            for key, value in {
                **page_headers(host, port, server),
                "Content-Length": str(MAX_BODY_BYTES + 1),
            }.items()
        )
        answer = exchange(
            host, port, f"POST /review/S01/T01 HTTP/1.1\r\n{head}\r\n".encode() + smuggled
        )
        assert answer.startswith(b"HTTP/1.1 413 "), answer[:200]
        assert answer.count(b"HTTP/1.1 ") == 1, answer  # the hidden request got no answer
        assert b"Connection: close" in answer
        assert b'"trials"' not in answer


def test_a_refused_write_does_not_answer_the_request_in_its_body(
    one_trial_copy: Acquisition,
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with served(synced, reports) as (host, port, server):
        smuggled = f"GET /api/queue HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode()
        headers = {**page_headers(host, port, server), TOKEN_HEADER: "wrong"}
        headers["Content-Length"] = str(len(smuggled))
        head = "".join(f"{key}: {value}\r\n" for key, value in headers.items())
        answer = exchange(
            host, port, f"POST /review/S01/T01 HTTP/1.1\r\n{head}\r\n".encode() + smuggled
        )
        assert answer.startswith(b"HTTP/1.1 403 ") and answer.count(b"HTTP/1.1 ") == 1, answer


@pytest.mark.parametrize(
    ("lines", "reason"),
    [
        (["Content-Length: abc"], "is not a byte count"),
        (["Content-Length: -1"], "is not a byte count"),
        (["Content-Length: 1e3"], "is not a byte count"),
        (["Content-Length: 5", "Content-Length: 6"], "two different Content-Length"),
        (["Transfer-Encoding: chunked"], "Transfer-Encoding"),
    ],
)
def test_malformed_framing_is_a_400_without_traceback(
    one_trial_labelled: Acquisition,
    lines: list[str],
    reason: str,
    capfd: pytest.CaptureFixture[str],
) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (host, port, _):
        for method in ("GET /api/queue", "POST /review/S01/T01"):
            head = "".join(f"{line}\r\n" for line in [f"Host: {host}:{port}", *lines])
            answer = exchange(host, port, f"{method} HTTP/1.1\r\n{head}\r\nhello".encode())
            assert answer.startswith(b"HTTP/1.1 400 "), answer[:200]
            assert reason in json.loads(answer.split(b"\r\n\r\n", 1)[1])["error"]
            assert answer.count(b"HTTP/1.1 ") == 1
    assert "Traceback" not in capfd.readouterr().err


def test_a_get_with_a_body_is_refused(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (host, port, _):
        smuggled = b"GET /api/queue HTTP/1.1\r\nHost: x\r\n\r\n"
        head = f"Host: {host}:{port}\r\nContent-Length: {len(smuggled)}\r\n"
        answer = exchange(host, port, f"GET /queue HTTP/1.1\r\n{head}\r\n".encode() + smuggled)
        assert answer.startswith(b"HTTP/1.1 400 ") and answer.count(b"HTTP/1.1 ") == 1, answer


def test_an_unexpected_error_is_one_line_without_traceback(
    one_trial_labelled: Acquisition,
    capfd: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    with served(synced, reports) as (host, port, server):

        def broken() -> list[dict[str, Any]]:
            raise RuntimeError("the disk said no")

        monkeypatch.setattr(server.site, "queue", broken)
        connection = http.client.HTTPConnection(host, port, timeout=30)
        connection.request("GET", "/api/queue")
        response = connection.getresponse()
        answer = json.loads(response.read())
        connection.close()
    assert response.status == 500
    assert answer == {"error": "RuntimeError: the disk said no"}
    assert "Traceback" not in capfd.readouterr().err
