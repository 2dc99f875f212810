"""Errors the product raises on bad input: each names the file and the field at fault."""


class InputError(ValueError):
    """Bad user input (a file, a config field, a frame): the message says which and why."""


class FrameError(InputError):
    """A depth/colour frame that cannot be used (wrong dtype, shape, all invalid)."""
