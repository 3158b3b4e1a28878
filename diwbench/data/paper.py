"""The paper's meshes and slice table, when the shared reference folder is present.

Location: $DIWBENCH_SHARED_DATA if set, else `<repo>/../shared/data`. Nothing from it is
copied into the project; everything here returns None / raises when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

from diwbench.data.dataset import SliceDataset, mesh_folder_dataset
from diwbench.data.splits import SplitSpec
from diwbench.geometry.errors import ParameterError

PAPER_DATASET_NAME = "paper-v1"


def shared_data_dir() -> Path | None:
    """The shared reference data folder, or None if absent."""
    env = os.environ.get("DIWBENCH_SHARED_DATA")
    path = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"
    return path if path.is_dir() else None


def paper_dataset(data_dir: str | os.PathLike | None = None, split: SplitSpec = SplitSpec()) -> SliceDataset:
    """The paper's slices: `paper_stls/` with `paper_slices.csv` (136 rows, 114 with a mesh)."""
    root = Path(data_dir) if data_dir is not None else shared_data_dir()
    if root is None or not (root / "paper_stls").is_dir() or not (root / "paper_slices.csv").is_file():
        raise ParameterError(
            f"paper data: expected paper_stls/ and paper_slices.csv under {root or '../shared/data'} "
            "(set DIWBENCH_SHARED_DATA)"
        )
    return mesh_folder_dataset(root / "paper_stls", root / "paper_slices.csv", name=PAPER_DATASET_NAME, split=split)
