"""Datasets: the HDF5 episode format (`hdf5`) and offline data collection (`collect`).

    from tarp_core.data.hdf5 import open_dataset, DatasetWriter, Episode, dataset_checksum
    from tarp_core.data.collect import collect
"""

from tarp_core.data.hdf5 import (FORMAT_VERSION, Dataset, DatasetWriter, Episode, dataset_checksum,
                                 open_dataset, validate_dataset)

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetWriter", "Episode", "dataset_checksum", "open_dataset",
           "validate_dataset"]
