import pytest

from tests.train.flights import fly_circle, write_dataset


@pytest.fixture(scope="session")
def flights():
    """Six 8 s flights of the circle task by the noisy PID expert (about 0.5 s of CPU)."""
    return [fly_circle(seed, 8.0) for seed in range(6)]


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory, flights):
    """A real LeRobot dataset (no video) of those flights: 6 episodes x 400 frames at 50 Hz."""
    return write_dataset(tmp_path_factory.mktemp("ds") / "circle", flights)
