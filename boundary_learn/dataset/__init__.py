"""Dataset directories: manifest + checksummed, memory-mappable shards (see :mod:`.store`)."""

from boundary_learn.dataset.store import (
    SCHEMA_VERSION,
    Dataset,
    DatasetWriter,
    check_robot,
    load_dataset,
    read_manifest,
)

__all__ = [
    "SCHEMA_VERSION",
    "Dataset",
    "DatasetWriter",
    "check_robot",
    "load_dataset",
    "read_manifest",
]
