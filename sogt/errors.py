"""The one error type for mistakes a user can cause (bad input, bad paths)."""


class SogtError(Exception):
    """A user-facing error; its message is one line, shown without a traceback."""
