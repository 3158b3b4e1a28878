"""Slice datasets: the embedded procedural default, mesh folders (Thingi10K, ABC, the paper's
meshes), deterministic splits by mesh, and padded SliceBatches for jit. See docs/slicing.md.

For environments:

    from diwbench.data import load_slice_batch
    batch, report = load_slice_batch("procedural", split="train")   # SliceBatch, BuildReport
    one = take_slice(batch, idx)                                     # inside jit
"""

from __future__ import annotations

import os

from diwbench.data.batch import SliceBatch, sample_indices, segments_needed, stack_slices, take_slice
from diwbench.data.dataset import (
    BuildReport,
    SliceDataset,
    config_digest,
    mesh_folder_dataset,
    procedural_dataset,
    procedural_specs,
)
from diwbench.data.mesh_folder import index_mesh_files, mesh_folder_specs, read_slice_table
from diwbench.data.paper import paper_dataset, shared_data_dir
from diwbench.data.procedural import SHAPES, make_shape, parse_shape_spec
from diwbench.data.specs import SliceSpec, build_slice, procedural_spec
from diwbench.data.splits import HELD_OUT, TRAIN, SplitSpec, assign_splits, split_id
from diwbench.geometry.config import SliceConfig


def get_dataset(dataset: str | os.PathLike | SliceDataset = "procedural", **kwargs) -> SliceDataset:
    """A SliceDataset by name: "procedural" (embedded default; kwargs n, seed, shapes, split),
    "paper" (shared reference meshes; kwargs data_dir, split), a mesh folder path (kwargs
    table, name, split), or a SliceDataset (returned as is)."""
    if isinstance(dataset, SliceDataset):
        return dataset
    if dataset == "procedural":
        return procedural_dataset(**kwargs)
    if dataset == "paper":
        return paper_dataset(**kwargs)
    return mesh_folder_dataset(dataset, **kwargs)


def load_slice_batch(
    dataset: str | os.PathLike | SliceDataset = "procedural",
    split: str = TRAIN,
    config: SliceConfig | None = None,
    max_segments: int | None = None,
    **dataset_kwargs,
) -> tuple[SliceBatch, BuildReport]:
    """Build one split of a dataset into a SliceBatch (skipping bad slices, counted in the
    report). `batch.dataset_id` and `report.identity` name the split; record them."""
    return get_dataset(dataset, **dataset_kwargs).slice_batch(split, config, max_segments)


__all__ = [
    "SliceBatch", "sample_indices", "segments_needed", "stack_slices", "take_slice", "BuildReport",
    "SliceDataset", "config_digest", "mesh_folder_dataset", "procedural_dataset", "procedural_specs",
    "index_mesh_files", "mesh_folder_specs", "read_slice_table", "paper_dataset", "shared_data_dir",
    "SHAPES", "make_shape", "parse_shape_spec", "SliceSpec", "build_slice", "procedural_spec",
    "HELD_OUT", "TRAIN", "SplitSpec", "assign_splits", "split_id", "SliceConfig", "get_dataset",
    "load_slice_batch",
]
