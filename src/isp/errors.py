"""User-facing errors: one line that names the file, key and shape at fault.

The command line prints ``str(error)`` of an :class:`ISPError` without a traceback and
exits with status 2; any other exception is a bug and keeps its traceback.
"""


class ISPError(Exception):
    """A problem with the user's input (files, names, configs), not a bug in the library."""


class ConfigError(ISPError):
    """An unknown policy, preset or config key, or a value of the wrong type."""


class CheckpointError(ISPError):
    """A checkpoint directory that is missing files, is corrupted or holds another policy."""


class DatasetError(ISPError):
    """A dataset file that is missing a group or key, or holds values of the wrong shape/dtype."""
