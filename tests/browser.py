"""Headless Chromium from Debian's packages, driven by selenium, for the tests of pages (the labeller, the docs).

The driver is Debian's chromedriver, named here, so selenium-manager never looks for (or downloads) another;
anything but the loopback address goes to a closed proxy port, so a page that fetches from the network shows a
console error, which the tests fail on. Without the browser a test skips (fails under CI: `needs.absent`).
Imported by name (pytest puts tests/ on sys.path)."""

import contextlib
import pathlib

import pytest
from needs import absent

CHROMIUM, CHROMEDRIVER = pathlib.Path("/usr/bin/chromium"), pathlib.Path("/usr/bin/chromedriver")


@contextlib.contextmanager
def chromium(window: str = "1280,900"):
    webdriver = pytest.importorskip("selenium.webdriver")
    if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
        absent("Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                 f"--window-size={window}", "--hide-scrollbars",
                 "--proxy-server=http://127.0.0.1:9"):  # loopback bypasses a proxy by default
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def console_errors(driver) -> list:
    """What the page logged as an error since the last call (the log is drained)."""
    return [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
