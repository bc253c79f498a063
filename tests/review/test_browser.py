"""The review page in headless Chromium: step frames with the keys, move a transition, save;
label-qc then applies the saved correction."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pandas as pd

from labelling.browser import console_errors, headless_chrome
from shared_acquisition import Acquisition
from walkit_data.formats.review import read_review
from walkit_data.labelling.pipeline import label_qc
from walkit_data.review.server import make_server, running


def wait_for(driver: Any, script: str, timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = driver.execute_script(f"return {script};")
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {script}")


def press(driver: Any, *keys: str, shift: bool = False) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    chain = ActionChains(driver)
    if shift:
        chain.key_down(Keys.SHIFT)
    for key in keys:
        chain.send_keys(key)
    if shift:
        chain.key_up(Keys.SHIFT)
    chain.perform()


def test_step_move_with_m_and_save(one_trial_copy: Acquisition) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial_dir = synced / "S01" / "T01"
    frames = pd.read_parquet(trial_dir / "frames.parquet")
    transitions = pd.read_parquet(trial_dir / "transitions.parquet")
    first = transitions[transitions["stream"] == "final"].sort_values("index").iloc[0]
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        driver.get(f"{url}/queue")
        wait_for(driver, "document.querySelectorAll('#queue tbody tr').length")
        driver.find_element(By.LINK_TEXT, "S01/T01").click()
        wait_for(driver, "window.walkitReview && window.walkitReview.metrics.openMs")
        press(driver, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT)
        wait_for(driver, "window.walkitReview.metrics.steps.length >= 1")
        assert "frame 3 " in driver.find_element(By.ID, "position").text
        press(driver, Keys.ARROW_RIGHT, shift=True)  # one second on
        position = driver.find_element(By.ID, "position").text
        seconds = float(position.split("·")[1].split()[0])
        assert abs(seconds - (frames["t_ns"].iloc[3] - frames["t_ns"].iloc[0]) / 1e9 - 1.0) < 0.05
        press(driver, "]")  # the first final transition after the cursor
        relative = (frames["t_ns"] - int(first["t_ns"])).abs()
        at_transition = int(np.argmin(relative.to_numpy()))
        assert (
            f"frame {frames['frame_index'].iloc[at_transition]} "
            in driver.find_element(By.ID, "position").text
        )
        press(driver, *[Keys.ARROW_RIGHT] * 5)
        driver.find_element(By.ID, "change-note").send_keys("heel off later")
        driver.execute_script("document.activeElement.blur()")  # keys go to the page again
        press(driver, "m", "a")
        driver.find_element(By.ID, "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('saved')")
        assert console_errors(driver) == []
        steps = driver.execute_script("return window.walkitReview.metrics.steps")
    assert steps and all(ms >= 0 for ms in steps)
    review = read_review(trial_dir)
    assert review is not None
    assert review.status == "accepted" and review.version == 1
    (correction,) = review.corrections
    assert correction.index == int(first["index"])
    assert (correction.from_label, correction.to_label) == (first["from_label"], first["to_label"])
    assert correction.previous_t_ns == int(first["t_ns"])
    assert correction.t_ns == int(frames["t_ns"].iloc[at_transition + 5])
    assert correction.note == "heel off later"

    # The pipeline uses it: the final transition moves, the frames in between change label.
    label_qc(synced, reports, jobs=1, show_progress=False)
    moved = pd.read_parquet(trial_dir / "transitions.parquet")
    final = moved[(moved["stream"] == "final") & (moved["index"] == correction.index)].iloc[0]
    assert int(final["t_ns"]) == correction.t_ns and final["origin"] == "manual"
    labels = pd.read_parquet(trial_dir / "labels.parquet")
    between = labels[
        (labels["t_ns"] >= correction.previous_t_ns) & (labels["t_ns"] < correction.t_ns)
    ]
    assert len(between) >= 4
    assert (between["label"] == correction.from_label).all()


def test_drag_a_boundary_with_the_mouse(one_trial_copy: Acquisition) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial_dir = synced / "S01" / "T01"
    transitions = pd.read_parquet(trial_dir / "transitions.parquet")
    second = transitions[(transitions["stream"] == "final") & (transitions["index"] == 1)].iloc[0]
    server = make_server(synced, reports, port=0)
    with running(server) as url, headless_chrome() as driver:
        driver.set_window_size(1200, 900)
        driver.get(f"{url}/review/S01/T01")
        wait_for(driver, "window.walkitReview && window.walkitReview.metrics.openMs")
        canvas = driver.find_element(By.ID, "timeline")
        # the boundary's x from the page's own layout, as an offset from the canvas centre
        offset = driver.execute_script(
            "const c = document.getElementById('timeline');"
            "return layout(c).x(state.final[1].t) - c.getBoundingClientRect().width / 2;"
        )
        ActionChains(driver).move_to_element_with_offset(
            canvas, round(offset), 0
        ).click_and_hold().move_by_offset(30, 0).release().perform()
        driver.find_element(By.ID, "save").click()
        wait_for(driver, "document.getElementById('message').textContent.startsWith('saved')")
    review = read_review(trial_dir)
    assert review is not None
    (correction,) = review.corrections
    assert correction.index == 1
    assert correction.previous_t_ns == int(second["t_ns"])
    assert correction.t_ns > correction.previous_t_ns  # dragged to the right: later
