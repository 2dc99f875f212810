import numpy as np
import pytest

from tracker.paths import shared_path  # noqa: F401


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def shared_or_skip(*parts):
    p = shared_path(*parts)
    if not p.exists():
        pytest.skip(f"shared data not present: {p}")
    return p
