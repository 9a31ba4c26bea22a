"""Shared fixtures. Real dataset samples are read from $CFFGN_SAMPLE_DATA (set by .ci/run); never copied here."""
import os
from pathlib import Path

import pytest

SAMPLE_ENV = "CFFGN_SAMPLE_DATA"


@pytest.fixture(scope="session")
def sample_data() -> Path:
    """Root holding cornell/01/ and jacquard/<object>/ real samples; skips the test where unset."""
    root = os.environ.get(SAMPLE_ENV)
    if not root:
        pytest.skip(f"{SAMPLE_ENV} is not set (the real dataset samples live outside the repository)")
    path = Path(root)
    if not path.is_dir():
        pytest.fail(f"{SAMPLE_ENV}={root} is not a directory")
    return path
