"""The two ways a run ends early, shared by the core, the CLI and the Blender layer."""


class InputError(ValueError):
    """Bad input (unreadable or huge image, no figure, malformed joints file): a one-line reason."""


class Cancelled(Exception):
    """The user cancelled the run; nothing was produced."""
