import os
from pathlib import Path

import pytest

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
