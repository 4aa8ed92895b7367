"""Shared pytest fixtures."""

import os

# before numpy, as brain-motion and the node set it: with BLAS threads the two diagnosis
# processes of test_identification_loop's real-pair halves took 166 s instead of 54 s
# (scripts/run_tests.sh exports it too, in case a plugin imports numpy first)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="session")
def measured_dir():
    """The read-only measured-data folder (BRAIN_MOTION_MEASURED or <repo>/../shared/data/measured).

    Skips the test cleanly when the folder is absent.
    """
    path = os.environ.get("BRAIN_MOTION_MEASURED") or os.path.join(REPO, "..", "shared", "data", "measured")
    if not os.path.isdir(path):
        pytest.skip(f"measured data not found at {path} (set BRAIN_MOTION_MEASURED)")
    return path
