"""The project's exceptions. The command line turns any :class:`S2P2Error` into one line and exit code 2."""


class S2P2Error(Exception):
    """A problem the user can fix (bad input, bad configuration, missing hardware)."""


class UsageError(S2P2Error):
    """A command line or configuration that cannot be carried out as written."""


class MissingDependencyError(S2P2Error):
    """An optional package (pyrealsense2, torch, ...) that a feature needs is not installed."""
