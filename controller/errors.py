"""Errors a user can act on. The command line prints them as one line (a traceback only with --debug)."""


class WmraError(Exception):
    """A failure caused by input or environment, with a message that names what was wrong and where."""


class ConfigError(WmraError):
    """A configuration file that is missing, unreadable, or holds an unknown key or a wrong type."""
