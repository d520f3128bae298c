"""Shared test fixtures."""

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


#: How often a failed ``slow`` test (real processes, wall clocks, loopback Zenoh) runs again.
SLOW_RERUNS = 1


def pytest_collection_modifyitems(config, items) -> None:
    """Tests marked ``slow`` run real processes against wall-clock bounds (loop overruns,
    latencies, rates) on a shared 2-core machine: one that fails runs once more, and the
    report says so ("R"). Each clean-clone CI run of 2026-12-23 failed a different one of
    them on timing alone and passed it when run again; a defect fails both runs."""
    for item in items:
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=SLOW_RERUNS))
