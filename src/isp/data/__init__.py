"""robomimic/MimicGen HDF5 datasets to training batches: reading, checks, conversion, normalisation, augmentation."""

from isp.data.config import DataConfig
from isp.data.synthetic import write_robomimic_file

__all__ = ["DataConfig", "write_robomimic_file"]
