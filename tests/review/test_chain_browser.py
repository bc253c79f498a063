"""Page, then ELAN, then page in headless Chromium: the page sends its token and keeps the
history import-elan wrote; all three corrections of one transition stay, in order."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from labelling.browser import console_errors, headless_chrome
from shared_acquisition import Acquisition
from walkit_data.formats.review import read_review
from walkit_data.review.elan import export_elan, import_elan
from walkit_data.review.server import make_server, running

from .test_browser import press, wait_for
from .test_elan import edit, final_rows, set_edge

SAVED = "document.getElementById('message').textContent.startsWith('saved')"


def move_with_m(driver: object, index: int, frames: int) -> None:
    """Select final transition `index`, step `frames` camera frames from it, press m."""
    driver.execute_script(  # type: ignore[attr-defined]
        f"state.selected = {index}; showFrame(nearestFrame(state.final[{index}].t) + {frames});"
    )
    press(driver, "m")


def test_page_then_elan_then_page_in_the_browser(
    one_trial_copy: Acquisition, tmp_path: Path
) -> None:
    from selenium.webdriver.common.by import By

    synced, reports = one_trial_copy.synced, one_trial_copy.reports
    trial = synced / "S01" / "T01"
    frames = pd.read_parquet(trial / "frames.parquet")["t_ns"].to_numpy()
    server = make_server(synced, reports, port=0, author="dana")
    with running(server) as url, headless_chrome() as driver:
        driver.get(f"{url}/review/S01/T01")
        wait_for(driver, "window.walkitReview && window.walkitReview.metrics.openMs")
        move_with_m(driver, 1, 6)
        driver.find_element(By.ID, "save").click()
        wait_for(driver, SAVED)

        elan = tmp_path / "elan"
        assert export_elan(synced, elan, video=False).errors == []
        eaf = elan / "S01_T01.eaf"
        at = final_rows(eaf)[1][1]
        edit(eaf, lambda rows: set_edge(rows, 2, begin=at + 400))  # only the begin: a gap
        assert import_elan(elan, synced, author="ana").corrections == 1

        driver.get(f"{url}/review/S01/T01")  # the page loads import-elan's two corrections
        wait_for(driver, "window.walkitReview && window.walkitReview.metrics.openMs")
        assert driver.execute_script("return state.saved.length") == 2
        move_with_m(driver, 1, -3)
        driver.find_element(By.ID, "save").click()
        wait_for(driver, SAVED)
        assert console_errors(driver) == []
    review = read_review(trial)
    assert review is not None and review.version == 3
    first, second, third = review.corrections
    assert [c.author for c in review.corrections] == ["dana", "ana", "dana"]
    assert second.previous_t_ns == first.t_ns and third.previous_t_ns == second.t_ns
    assert third.t_ns in set(frames.tolist())  # the page moves to camera frames
    assert third.t_ns < second.t_ns
