"""What a test needs from the machine (../shared, libusb for pyrealsense2, root): absent, it skips with its
reason on a user's clone and fails under CI (CI=true), where a skip would hide that the check never ran.
Imported by name (pytest puts tests/ on sys.path)."""

import os

import pytest


def under_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def absent(reason: str):
    """Skip with `reason`, or under CI fail with it as one line."""
    if under_ci():
        pytest.fail(f"CI=true and a test's requirement is missing: {reason}", pytrace=False)
    pytest.skip(reason)


def import_or_absent(name: str, why: str = ""):
    """`pytest.importorskip(name)`, except that under CI a module that does not import fails the test."""
    try:
        return __import__(name)
    except ImportError as e:
        absent(f"{name} does not import ({e}){': ' + why if why else ''}")
