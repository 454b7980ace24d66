"""Shared pytest options: hardware tests are opt-in with --port / --camera."""

from __future__ import annotations

from pathlib import Path

import pytest

TEST_DATA = Path(__file__).resolve().parent / "data"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--port", default=None, help="serial port URL of a real horus-fw board")
    parser.addoption("--camera", default=None, help="index, device path or URL of a real camera")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    skip = pytest.mark.skip(reason="hardware test: give --port and/or --camera to run it")
    for item in items:
        if "hardware" in item.keywords and not (config.getoption("--port") or config.getoption("--camera")):
            item.add_marker(skip)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The test data shipped in the repository (``tests/data``, credits in its README)."""
    return TEST_DATA
