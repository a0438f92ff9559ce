"""robomimic/MimicGen HDF5 files and LeRobot dataset directories (:mod:`isp.data.lerobot`) to training
batches: reading, checks, conversion, normalisation, augmentation.

Entry points: :func:`build_datasets` (train / val datasets split by episode and the fitted
:class:`~isp.geometry.normalization.PositionNormalizer`), :func:`make_dataloader`,
:func:`inspect` / :func:`check` (also ``isp data info|check FILE``) and, for tests,
:func:`write_robomimic_file`.
"""

from isp.data.checks import check, inspect
from isp.data.config import DataConfig
from isp.data.dataset import SequenceDataset, build_datasets, fit_normalizer, split_episodes
from isp.data.loader import EpochDataLoader, EpochSampler, make_dataloader
from isp.data.synthetic import write_robomimic_file

__all__ = [
    "check",
    "inspect",
    "DataConfig",
    "SequenceDataset",
    "build_datasets",
    "fit_normalizer",
    "split_episodes",
    "EpochDataLoader",
    "EpochSampler",
    "make_dataloader",
    "write_robomimic_file",
]
