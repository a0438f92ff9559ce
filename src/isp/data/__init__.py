"""robomimic/MimicGen HDF5 datasets to training batches: reading, checks, conversion, normalisation, augmentation."""
