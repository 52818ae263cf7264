import logging

import pytest

from tests.train.flights import fly_circle, write_dataset

# lerobot logs a long traceback when torchcodec cannot load (it falls back to pyav)
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)


@pytest.fixture(scope="session")
def flights():
    """Six 8 s flights of the circle task by the noisy PID expert (about 0.5 s of CPU)."""
    return [fly_circle(seed, 8.0) for seed in range(6)]


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory, flights):
    """A real LeRobot dataset (no video) of those flights: 6 episodes x 400 frames at 50 Hz."""
    return write_dataset(tmp_path_factory.mktemp("ds") / "circle", flights)


@pytest.fixture(scope="session")
def data(dataset_dir):
    from train.data import load_dataset

    return load_dataset(dataset_dir)


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory, data):
    """A briefly trained checkpoint per policy type: {"mlp": folder, "history": folder}."""
    from train.trainer import TrainConfig, train

    out = {}
    for ptype, hist in (("mlp", None), ("history", 4)):
        folder = tmp_path_factory.mktemp(f"ckpt_{ptype}")
        train(data, folder, TrainConfig(policy=ptype, history=hist, epochs=3, batch_size=256, hidden=(64, 64),
                                        threads=1), progress=False)  # fmt: skip
        out[ptype] = folder
    return out
