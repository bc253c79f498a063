"""The review page as an annotator uses it (headless Chromium): nothing moves by accident, every
transition is reachable, moves undo exactly, unsaved edits are guarded, a failed save says why
and keeps the edits, a stale save can be redone on top of the other tab's."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pandas as pd

from labelling.browser import console_errors, headless_chrome
from shared_acquisition import Acquisition
from walkit_data.formats.review import Correction, Review, read_review, save_review
from walkit_data.labelling.pipeline import label_qc
from walkit_data.review.server import make_server, running

from .test_browser import press, wait_for

SCRIPT = Path(sys.executable).with_name("walkit-data")
OPENED = "window.walkitReview && window.walkitReview.metrics.openMs"


def open_page(driver: Any, url: str) -> None:
    driver.set_window_size(1400, 900)
    driver.get(f"{url}/review/S01/T01")
    wait_for(driver, OPENED)


def final_times(driver: Any) -> list[tuple[int, int]]:
    """(time on the page, automatic time) of every final transition, relative ns."""
    return [
        tuple(pair)
        for pair in driver.execute_script("return state.final.map(i => [i.t, i.original])")
    ]


def pending_corrections(driver: Any) -> int:
    return int(driver.execute_script("return state.corrections.size"))


def canvas_offset(driver: Any, t_script: str, row: str = "final") -> tuple[int, int]:
    """Where time `t_script` is on the timeline row `row`, as an offset from the canvas centre
    (what ActionChains.move_to_element_with_offset takes)."""
    x, y = driver.execute_script(
        "const c = document.getElementById('timeline'); const g = layout(c);"
        "const box = c.getBoundingClientRect();"
        f"const row = g.tracks.find(r => r.key === '{row}');"
        f"return [g.x({t_script}) - box.width / 2, row.y + row.h / 2 - box.height / 2];"
    )
    return round(x), round(y)


def test_a_click_selects_and_never_moves_a_boundary(one_trial_copy: Acquisition) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        before = final_times(driver)
        assert len(before) >= 2
        canvas = driver.find_element(By.ID, "timeline")
        for k in range(len(before)):
            x, y = canvas_offset(driver, f"state.final[{k}].t")
            ActionChains(driver).move_to_element_with_offset(canvas, x, y).click().perform()
            assert driver.execute_script("return state.selected") == k
            # a press that wobbles by less than the drag threshold is still a click
            ActionChains(driver).move_to_element_with_offset(
                canvas, x, y
            ).click_and_hold().move_by_offset(2, 0).release().perform()
            assert driver.execute_script("return state.selected") == k
        # a click away from any boundary selects the frame under it
        x, y = canvas_offset(driver, "(state.final[0].t + state.final[1].t) / 2")
        ActionChains(driver).move_to_element_with_offset(canvas, x, y).click().perform()
        frame = driver.execute_script("return state.frame")
        expected = driver.execute_script(
            "return nearestFrame((state.final[0].t + state.final[1].t) / 2)"
        )
        assert abs(frame - expected) <= 1
        assert final_times(driver) == before
        assert pending_corrections(driver) == 0
        assert driver.execute_script("return isDirty()") is False
        assert console_errors(driver) == []


def test_brackets_walk_every_transition_in_order(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        count = int(driver.execute_script("return state.final.length"))
        assert count >= 3
        visited = []
        for _ in range(count + 1):
            press(driver, "]")
            visited.append(driver.execute_script("return [state.selected, state.frame]"))
        frames = driver.execute_script("return state.final.map(i => nearestFrame(i.t))")
        assert [k for k, _ in visited] == [*range(count), count - 1]
        assert [f for _, f in visited] == [frames[k] for k in [*range(count), count - 1]]
        back = []
        for _ in range(count):
            press(driver, "[")
            back.append(driver.execute_script("return state.selected"))
        assert back == [*range(count - 2, -1, -1), 0]
        # from the middle of the trial, ] selects the first transition after the cursor
        driver.execute_script("showFrame(nearestFrame((state.final[1].t + state.final[2].t) / 2))")
        press(driver, "]")
        assert driver.execute_script("return state.selected") == 2
        # and m moves that one, nothing else
        before = final_times(driver)
        press(driver, "\ue014", "\ue014", "m")  # two frames on, move
        after = final_times(driver)
        assert [k for k in range(count) if after[k] != before[k]] == [2]


def test_undo_and_restore_give_back_the_automatic_time_exactly(one_trial_copy: Acquisition) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial_dir = synced / "S01" / "T01"
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        automatic = final_times(driver)
        press(driver, "]", "]", Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, "m")
        moved = final_times(driver)
        assert moved[1][0] != automatic[1][0] and pending_corrections(driver) == 1
        press(driver, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, "m")  # a second move of the same one

        for _ in range(2):
            ActionChains(driver).key_down(Keys.CONTROL).send_keys("z").key_up(
                Keys.CONTROL
            ).perform()
        assert final_times(driver) == automatic
        assert pending_corrections(driver) == 0
        assert driver.execute_script("return isDirty()") is False
        ActionChains(driver).key_down(Keys.CONTROL).key_down(Keys.SHIFT).send_keys("z").key_up(
            Keys.SHIFT
        ).key_up(Keys.CONTROL).perform()
        assert final_times(driver)[1] == moved[1]  # redo
        press(driver, "o")  # restore the automatic time
        assert final_times(driver) == automatic
        assert pending_corrections(driver) == 0
        assert console_errors(driver) == []

    # A saved correction, restored on the page and saved: label-qc puts the automatic time back.
    transitions = pd.read_parquet(trial_dir / "transitions.parquet")
    final = transitions[transitions["stream"] == "final"].sort_values("index")
    first = final.iloc[0]
    frames = pd.read_parquet(trial_dir / "frames.parquet")
    later = int(frames["t_ns"][frames["t_ns"] > int(first["t_ns"])].iloc[4])
    correction = Correction(
        index=int(first["index"]),
        from_label=int(first["from_label"]),
        to_label=int(first["to_label"]),
        t_ns=later,
        previous_t_ns=int(first["t_ns"]),
        author="someone",
        at="2026-01-01T00:00:00+00:00",
        note="",
    )
    save_review(
        trial_dir,
        Review(status="pending", note="", corrections=(correction,), version=0),
        expected_version=0,
    )
    label_qc(synced, reports, jobs=1, show_progress=False)  # transitions.parquet now says manual
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        page_t, page_automatic = final_times(driver)[0]
        t0 = int(frames["t_ns"].iloc[0])
        assert page_t == later - t0 and page_automatic == int(first["t_ns"]) - t0
        press(driver, "]", "o")
        assert final_times(driver)[0] == (page_automatic, page_automatic)
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('saved')")
    label_qc(synced, reports, jobs=1, show_progress=False)
    after = pd.read_parquet(trial_dir / "transitions.parquet")
    row = after[(after["stream"] == "final") & (after["index"] == int(first["index"]))].iloc[0]
    assert int(row["t_ns"]) == int(first["t_ns"])  # to the nanosecond


BEFORE_UNLOAD = (
    "const event = new Event('beforeunload', {cancelable: true});"
    "window.dispatchEvent(event); return event.defaultPrevented;"
)


def test_reload_with_unsaved_moves_warns(one_trial_copy: Acquisition) -> None:
    """Headless Chromium never shows the browser's own leave-page dialog, so the test asks the
    page's beforeunload handler directly whether it would (a cancelled event is that dialog)."""
    from selenium.webdriver.support import expected_conditions
    from selenium.webdriver.support.ui import WebDriverWait

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        assert driver.execute_script(BEFORE_UNLOAD) is False
        press(driver, "]", "\ue014", "\ue014", "m")
        assert driver.find_element("id", "dirty").is_displayed()
        assert driver.execute_script(BEFORE_UNLOAD) is True
        # the page's own navigation (the queue link, next/previous trial) asks in the page
        driver.find_element("id", "to-queue").click()
        alert = WebDriverWait(driver, 10).until(expected_conditions.alert_is_present())
        assert "Unsaved: 1 move" in alert.text
        alert.dismiss()
        assert driver.current_url.endswith("/review/S01/T01")
        assert pending_corrections(driver) == 1
        # a status or a trial note counts as an edit too
        press(driver, "o")
        assert driver.execute_script(BEFORE_UNLOAD) is False
        driver.find_element("id", "trial-note").send_keys("camera fogged")
        assert driver.execute_script(BEFORE_UNLOAD) is True
        driver.find_element("id", "trial-note").clear()
        driver.execute_script(
            "document.getElementById('trial-note').dispatchEvent(new Event('input'))"
        )
        assert driver.execute_script(BEFORE_UNLOAD) is False
        driver.find_element("id", "to-queue").click()  # nothing unsaved: no question
        wait_for(driver, "location.pathname === '/queue'")


@contextmanager
def review_process(synced: Path, reports: Path) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """`walkit-data review` as its own process (killing it closes every connection)."""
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
        match = re.search(r"http://[^\s/#]+", first)
        assert match, first
        yield process, match.group(0)
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()


def test_a_save_with_the_server_gone_says_so_and_keeps_the_edits(
    one_trial_copy: Acquisition,
) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    with review_process(synced, reports) as (process, url), headless_chrome() as driver:
        open_page(driver, url)
        press(driver, "]", "\ue014", "\ue014", "\ue014", "m", "a")
        moved = final_times(driver)
        process.kill()
        process.wait()
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('not saved')")
        message = driver.find_element("id", "message")
        assert "does not answer" in message.text and "kept" in message.text
        assert message.get_attribute("class") == "error"
        assert final_times(driver) == moved and pending_corrections(driver) == 1
        assert driver.execute_script("return state.status") == "accepted"
        assert driver.execute_script("return isDirty()") is True
    assert read_review(synced / "S01" / "T01") is None


def test_a_refused_save_says_why(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        press(driver, "]", "\ue014", "m")
        # another shape than the contract's: the server answers 400 with its reason
        driver.execute_script("state.status = 'maybe'")
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('not saved')")
        text = driver.find_element("id", "message").text
        assert "status" in text and "kept" in text
        assert pending_corrections(driver) == 1


def test_a_stale_save_reloads_and_keeps_this_tabs_edits(one_trial_copy: Acquisition) -> None:
    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial_dir = synced / "S01" / "T01"
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        first_tab = driver.current_window_handle
        press(driver, "]", "\ue014", "\ue014", "m")
        mine = final_times(driver)[0][0]
        # another tab moves transition 1 and saves first
        driver.switch_to.new_window("tab")
        open_page(driver, url)
        press(driver, "]", "]", "\ue014", "m", "r")
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('saved')")
        theirs = final_times(driver)[1][0]
        driver.close()
        driver.switch_to.window(first_tab)
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('not saved')")
        assert "another tab" in driver.find_element("id", "message").text
        assert pending_corrections(driver) == 1
        driver.find_element("id", "reload-keep").click()
        wait_for(
            driver, "document.getElementById('message').textContent.startsWith('loaded version 1')"
        )
        times = final_times(driver)
        assert times[0][0] == mine and times[1][0] == theirs
        assert driver.execute_script("return state.status") == "rejected"  # theirs: I set none
        driver.find_element("id", "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('saved')")
    review = read_review(trial_dir)
    assert review is not None and review.version == 2 and review.status == "rejected"
    assert sorted({c.index for c in review.corrections}) == [0, 1]


def test_timeline_zooms_to_frames_and_back(one_trial_copy: Acquisition) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        open_page(driver, url)
        full = driver.execute_script("return state.view.t1 - state.view.t0")
        press(driver, "]", "f")
        span, width, period = driver.execute_script(
            "const g = layout(document.getElementById('timeline'));"
            "return [state.view.t1 - state.view.t0, g.plotWidth, state.period]"
        )
        assert width / (span / period) >= 20  # px per camera frame
        cursor = driver.execute_script("return state.data.t_ns[state.frame]")
        view = driver.execute_script("return [state.view.t0, state.view.t1]")
        assert view[0] <= cursor <= view[1]
        # a drag at that zoom moves the boundary by whole frames
        canvas = driver.find_element(By.ID, "timeline")
        x, y = canvas_offset(driver, "state.final[0].t")
        ActionChains(driver).move_to_element_with_offset(
            canvas, x, y
        ).click_and_hold().move_by_offset(round(3 * width / (span / period)), 0).release().perform()
        t, automatic = final_times(driver)[0]
        frames = driver.execute_script("return state.data.t_ns")
        assert t in frames and t > automatic
        # 3 frames on from the frame nearest the automatic time (an Xsens time, at 60 Hz, need
        # not be a camera frame's)
        start = min(frames, key=lambda f: abs(f - automatic))
        assert sum(1 for f in frames if start < f <= t) == 3
        press(driver, "0")
        assert driver.execute_script("return state.view.t1 - state.view.t0") == full
        # the band stays visible: never narrower than MIN_BAND_PX
        widths = driver.execute_script(
            "const g = layout(document.getElementById('timeline'));"
            "return state.final.filter(i => i.band).map(i => bandRect(g, i.band)[1])"
        )
        assert all(w >= 6 for w in widths)
