"""`walkit-data review` as a real process: serves, stops on Ctrl-C, keeps its subcommands."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

from shared_acquisition import Acquisition
from walkit_data.review.server import TOKEN_HEADER as TOKEN

SCRIPT = Path(sys.executable).with_name("walkit-data")


def test_serves_until_ctrl_c(one_trial_labelled: Acquisition) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    process = subprocess.Popen(
        [str(SCRIPT), "review", str(synced), "--reports", str(reports), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=os.environ.copy(),
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()
        assert first.startswith(f"review: serving {synced} on http://127.0.0.1:"), first
        base = first.split(" on ")[1].split("/queue")[0]
        with urllib.request.urlopen(f"{base}/api/queue", timeout=30) as response:
            assert [row["trial"] for row in json.load(response)["trials"]] == ["S01/T01"]
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
        assert "review: stopped" in process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_missing_synced_is_a_usage_error(tmp_path: Path) -> None:
    result = subprocess.run(
        [str(SCRIPT), "review", str(tmp_path / "nothing")], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert "synced folder not found: run `walkit-data sync` first" in result.stderr


def test_subcommands_are_not_taken_for_the_synced_folder(tmp_path: Path) -> None:
    result = subprocess.run(
        [str(SCRIPT), "review", "import-elan", str(tmp_path / "no-elan"), str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "ELAN folder not found" in result.stderr


def test_off_loopback_it_prints_an_address_with_the_token_and_the_author(
    one_trial_labelled: Acquisition,
) -> None:
    synced, reports = one_trial_labelled.synced, one_trial_labelled.reports
    process = subprocess.Popen(
        [
            *(str(SCRIPT), "review", str(synced), "--reports", str(reports), "--port", "0"),
            *("--host", "127.0.0.2", "--author", "ana"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=os.environ.copy(),
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline()
        url = first.split(" on ")[1].split()[0]
        assert url.startswith("http://127.0.0.2:") and "/queue?token=" in url, first
        assert "are signed ana (--author NAME to change)" in process.stdout.readline()
        base, token = url.split("/queue?token=")
        try:
            urllib.request.urlopen(f"{base}/api/queue", timeout=30)
            raise AssertionError("read without the token")
        except urllib.error.HTTPError as error:
            assert error.code == 403
        request = urllib.request.Request(f"{base}/api/trial/S01/T01", headers={TOKEN: token})
        with urllib.request.urlopen(request, timeout=30) as response:
            assert json.load(response)["author"] == "ana"
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
        assert "Traceback" not in process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
