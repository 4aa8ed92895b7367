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


@pytest.fixture(scope="session")
def truth_cases(measured_dir, tmp_path_factory):
    """``truth_cases(layers, cases=None) -> (folder, manifest)``: the case bags of
    ``identification.truth_sim.write_cases`` (30 impacts of the measured skull kinematics,
    seed 0: what the identification tests use), each written once per session into one
    folder as ``<layer>_<case>.mcap``. Three test modules diagnose the same cases; they read
    the bags and write nowhere beside them."""
    from brain_motion_node.identification.truth_sim import (BRAIN_CASES, SENSING_CASES,
                                                            load_skull_kinematics, write_case)
    root = tmp_path_factory.mktemp("truth_cases")
    kin = load_skull_kinematics(measured_dir, 30)
    assert kin, "no skull kinematics in the measured data"
    written = {}

    def get(layers, cases=None):
        manifest = []
        for layer in layers:
            for case in (BRAIN_CASES if layer == "brain" else SENSING_CASES):
                if cases is not None and case not in cases:
                    continue
                if (layer, case) not in written:
                    written[(layer, case)] = write_case(root / f"{layer}_{case}.mcap", layer, case, kin)
                manifest.append(written[(layer, case)])
        return root, manifest
    return get
