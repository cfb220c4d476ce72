"""Datasets: the HDF5 episode format (`hdf5`) and a collected file's path and episode seeds (`datasets`).

    from tarp_core.data.hdf5 import open_dataset, DatasetWriter, Episode, dataset_checksum
    from tarp_core.data.datasets import dataset_path, episode_seed

Collecting (envs and policies) is the run layer's: `from tarp_core.runs.collect import collect`.
"""

from tarp_core.data.hdf5 import (FORMAT_VERSION, Dataset, DatasetWriter, Episode, dataset_checksum,
                                 open_dataset, validate_dataset)

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetWriter", "Episode", "dataset_checksum", "open_dataset",
           "validate_dataset"]
