"""The one error type for mistakes a user can cause (bad input, bad paths)."""


class SogtError(Exception):
    """A user-facing error; its message is one line, shown without a traceback."""


class SogtWarning(UserWarning):
    """Something a user should know that does not stop the job; the CLI shows it as one line."""


def check_at_least(**settings) -> None:
    """Raise SogtError for the first setting below its least value: name=(value, least), the
    name as its command-line option without the dashes (underscores for hyphens); a value of
    None (the setting's default: none) passes."""
    for name, (value, least) in settings.items():
        if value is not None and value < least:
            raise SogtError(f"--{name.replace('_', '-')} must be at least {least}, not {value}")
