import warnings
from pathlib import Path

import pytest
import torch

# Tests use small batches: on a 2-core machine one thread is several times faster for them.
torch.set_num_threads(1)

warnings.filterwarnings("ignore", message=".*environment's reward functions were updated.*")


@pytest.fixture(scope="session")
def umaze_dataset(tmp_path_factory) -> Path:
    """A small regenerated maze2d-umaze-v1 dataset in the D4RL layout (a few thousand steps)."""
    from ctp.datagen.maze2d import generate_maze2d

    path = tmp_path_factory.mktemp("data") / "umaze.hdf5"
    generate_maze2d("maze2d-umaze-v1", path, steps=6_000, seed=0, progress=False)
    return path


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, umaze_dataset) -> Path:
    """A run folder of the `tiny` preset trained on the small U-maze dataset (about 2 s)."""
    from ctp.config import preset
    from ctp.training.train import train

    out = tmp_path_factory.mktemp("tiny_run") / "run"
    return train(preset("tiny", "maze2d-umaze-v1"), umaze_dataset, out, progress=False)
