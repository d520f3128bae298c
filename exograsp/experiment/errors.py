"""The experiment's error: bad options, unreadable test meshes, too few demonstrations."""


class ExperimentError(Exception):
    """An experiment cannot run; the message says what was expected, what came, and how to fix it."""
