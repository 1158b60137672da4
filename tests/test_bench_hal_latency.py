"""bench/hal_latency.py: the emulated adapter's own round trip (the whole-loop runs are the bench's)."""

from __future__ import annotations

import pytest
from conftest import load_bench


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("hal_latency.py")


def test_adapter_round_trip_loses_nothing_and_times_each_direction(bench) -> None:
    result = bench.adapter_round_trip(duration_s=0.05, rate_hz=1000.0)
    assert result["frames"] == 50 and result["lost"] == 0
    for name in ("round_trip", "host_to_device", "device_to_host"):
        assert result[name]["n"] == 50 and 0 < result[name]["p50_ms"] <= result[name]["max_ms"]
