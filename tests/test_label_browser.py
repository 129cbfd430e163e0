"""The labelling page in a real browser (headless Chromium, real mouse and key events) over synthetic frames
with the shipped RGB model's proposals: accept one, reject one, draw a grasp from jaw to jaw, give it an object
id, undo and redo, reload, meet a save from another tab; then the files on disk are checked with the Cornell
reader. The screenshot is kept as docs/figures/label-page.png."""

import math
import pathlib
import threading

import numpy as np
import pytest
from browser import chromium, console_errors

pytest.importorskip("flask")

from jaxgrasp.camera_grasps import CameraFrame  # noqa: E402
from jaxgrasp.capture import CaptureWriter  # noqa: E402
from jaxgrasp.data.cornell import CornellReader  # noqa: E402
from jaxgrasp.grasp import Grasp, corners  # noqa: E402
from jaxgrasp.robot import REALSENSE_D435_640X480  # noqa: E402

SCREENSHOT = pathlib.Path(__file__).resolve().parents[1] / "docs" / "figures" / "label-page.png"
FIELDS = ("x", "y", "angle", "width", "length")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from werkzeug.serving import make_server

    from jaxgrasp.commands.label import build_proposer
    from jaxgrasp.data.synthetic import generate_sample
    from jaxgrasp.label.server import allowed_hosts_for, create_app
    from jaxgrasp.label.store import FrameStore

    folder = tmp_path_factory.mktemp("label") / "frames"
    writer = CaptureWriter(folder)
    for seed in (0, 1, 2):
        scene = generate_sample(seed, 0, multi=True)
        writer.save(CameraFrame(depth=scene.depth, depth_scale=None, rgb=scene.rgb,
                                intrinsics=REALSENSE_D435_640X480))
    store = FrameStore(folder)
    allowed = set()
    proposer = build_proposer(None, store, 5, -math.inf)  # the shipped RGB model, its top 5 peaks
    server = make_server("127.0.0.1", 0, create_app(store, proposer, allowed_hosts=allowed), threaded=True)
    allowed.update(allowed_hosts_for("127.0.0.1", server.server_port))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield folder, f"http://127.0.0.1:{server.server_port}/"
    server.shutdown()
    server.server_close()


def saved(driver, tag: str, timeout: float = 60):
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout).until(lambda d: d.execute_script("return document.body.dataset.saved") == tag,
                                         message=f"the page never said it saved {tag}")


def panel_items(driver, list_id):
    from selenium.webdriver.common.by import By

    return driver.find_elements(By.CSS_SELECTOR, f"#{list_id} li")


def test_label_a_frame_with_the_mouse_and_keys_and_find_it_on_disk(served):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    folder, url = served
    with chromium("1400,900") as driver:
        driver.get(url)
        WebDriverWait(driver, 120).until(lambda d: len(panel_items(d, "proposals")) >= 2,
                                         message="no proposals from the shipped model")
        assert driver.find_element(By.ID, "frame-name").text.startswith("pcd0000 (640x480)")
        proposals = driver.execute_script("return window.jaxgraspLabel.state.frame.proposals")
        assert [p["status"] for p in proposals] == ["pending"] * len(proposals)
        assert len(proposals) >= 2 and proposals[0]["quality"] >= proposals[1]["quality"]

        # accept the best proposal: select it in the panel, press a
        panel_items(driver, "proposals")[0].click()
        ActionChains(driver).send_keys("a").perform()
        saved(driver, "pcd0000@1")
        # reject the second: select it, press x
        panel_items(driver, "proposals")[1].click()
        ActionChains(driver).send_keys("x").perform()
        saved(driver, "pcd0000@2")

        # draw a grasp from jaw to jaw with the mouse, on an empty part of the table
        a, b = (120.0, 400.0), (170.0, 430.0)
        canvas = driver.find_element(By.ID, "canvas")
        size = canvas.size
        (ax, ay), (bx, by) = (driver.execute_script("return window.jaxgraspLabel.toCanvas(arguments[0], arguments[1])",
                                                    *p) for p in (a, b))
        start = (round(ax - size["width"] / 2), round(ay - size["height"] / 2))
        chain = ActionChains(driver).move_to_element_with_offset(canvas, *start).click_and_hold()
        for k in range(1, 6):  # a drag in steps, as a hand makes it
            chain.move_by_offset(round((bx - ax) * k / 5) - round((bx - ax) * (k - 1) / 5),
                                 round((by - ay) * k / 5) - round((by - ay) * (k - 1) / 5))
        chain.release().perform()
        saved(driver, "pcd0000@3")
        ActionChains(driver).send_keys("3").perform()  # its object id
        saved(driver, "pcd0000@4")
        ActionChains(driver).key_down(Keys.CONTROL).send_keys("z").key_up(Keys.CONTROL).perform()  # undo the id
        saved(driver, "pcd0000@5")
        assert "id 0" in panel_items(driver, "grasps")[1].text
        ActionChains(driver).key_down(Keys.CONTROL).send_keys("y").key_up(Keys.CONTROL).perform()  # and redo it
        saved(driver, "pcd0000@6")
        driver.save_screenshot(str(SCREENSHOT))
        assert console_errors(driver) == []

        # the files: the accepted proposal and the drawn grasp (id 3), the rejected one as a negative
        sample = CornellReader(folder).load(0)
        assert sample.name == "pcd0000"
        np.testing.assert_array_equal(sample.rectangles[0], corners(*(proposals[0][k] for k in FIELDS))[0])
        np.testing.assert_array_equal(sample.negatives, corners(*(proposals[1][k] for k in FIELDS)))
        np.testing.assert_array_equal(sample.object_ids, [0, 3])
        drawn = Grasp.from_rectangle(sample.rectangles[1])
        zoom = driver.execute_script("return window.jaxgraspLabel.state.zoom")
        px = 1.5 / zoom  # the mouse moves in whole CSS pixels
        assert abs(drawn.x - 145) < px and abs(drawn.y - 415) < px
        assert abs(drawn.width - math.hypot(50, 30)) < 2 * px and drawn.length == pytest.approx(drawn.width / 2)
        assert abs(math.degrees(drawn.angle) - math.degrees(math.atan2(-30, 50))) < 2.5

        # a reload opens the first frame not labelled; the list says what is done; pcd0000 shows what was saved
        driver.refresh()
        WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "frame-name").text.startswith("pcd0001"))
        assert "1 labelled" in driver.find_element(By.ID, "counts").text
        driver.find_element(By.CSS_SELECTOR, '#frames li[data-name="pcd0000"]').click()
        WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "frame-name").text.startswith("pcd0000"))
        WebDriverWait(driver, 60).until(lambda d: len(panel_items(d, "grasps")) == 2)
        statuses = driver.execute_script(
            "const S = window.jaxgraspLabel.state; return S.frame.proposals.map(p => p.status)")
        assert statuses[:2] == ["accepted", "rejected"]
        assert "id 3" in panel_items(driver, "grasps")[1].text

        # another tab saves the frame; a change here is refused with a clear message and nothing is lost
        import json
        import urllib.request

        on_disk = json.load(urllib.request.urlopen(url + "api/frames/pcd0000"))
        body = {"version": on_disk["version"], "grasps": on_disk["grasps"][:1], "negatives": on_disk["negatives"]}
        request = urllib.request.Request(url + "api/frames/pcd0000", data=json.dumps(body).encode(), method="PUT",
                                         headers={"Content-Type": "application/json"})
        assert urllib.request.urlopen(request).status == 200
        ActionChains(driver).send_keys(Keys.TAB).send_keys(Keys.DELETE).perform()  # select the first grasp, delete
        WebDriverWait(driver, 30).until(lambda d: d.find_element(By.ID, "banner").is_displayed())
        assert "saved elsewhere" in driver.find_element(By.ID, "banner-text").text
        assert len(CornellReader(folder).load(0).rectangles) == 1  # the other tab's save stands
        driver.find_element(By.ID, "banner-reload").click()
        WebDriverWait(driver, 30).until(lambda d: len(panel_items(d, "grasps")) == 1)
        errors = console_errors(driver)
        assert [e for e in errors if "409" not in e["message"]] == []  # the refused save is the only one
