from pathlib import Path

import pytest
import structlog

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def oda_data() -> Path:
    """Excerpts of the ODA dataset (MIT licence), vendored under tests/data (see its README.md)."""
    return REPO / "tests" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data, for the real DAVIS240C recordings: their licence is not stated, so they are not vendored."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} is absent: the real recordings' licence is not stated, so they are read from "
                    "../shared beside the checkout only")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _structlog_config_restored():
    """Each test starts from the logging configuration the one before it found: a CLI entry point under test (a
    bench raising the level to warnings) must not hide a later test's info events from structlog's capture_logs."""
    saved = structlog.get_config()
    yield
    structlog.configure(**saved)


def pytest_collection_modifyitems(items):
    """Tests marked slow run first (the order is otherwise kept): under `pytest -n 2` a long test then overlaps the
    rest of the suite instead of starting near its end and running alone."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
