"""Shared fixtures for the RC protocol tests."""

from pathlib import Path

import pytest

# tests/rc/conftest.py -> repo root is parents[2]; the shared captures sit beside the repo.
CAPTURE = Path(__file__).resolve().parents[2] / ".." / "shared" / "captures" / "sbus2_r7008SB.csv"


@pytest.fixture(scope="session")
def sbus2_capture() -> tuple[list[float], bytes]:
    """(per-byte times in s, bytes) of the Futaba R7008SB SBUS2 capture (PX4 test data)."""
    if not CAPTURE.is_file():
        pytest.skip(f"SBUS2 capture not found at {CAPTURE.resolve()} (expected ../shared/captures beside the repo)")
    times, data = [], bytearray()
    for line in CAPTURE.read_text().splitlines()[1:]:
        if not line.strip():
            continue
        cols = line.split(",")
        times.append(float(cols[0]))
        data.append(int(cols[1], 16))
    return times, bytes(data)
