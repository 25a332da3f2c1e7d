"""Errors that the CLI reports as one line (no traceback)."""


class InputError(Exception):
    """Bad input from the user: a file, an argument or a workspace. The message
    names the file or argument and the problem in one line."""


class ChangedOptions(InputError):
    """An output made with other options or inputs than a rerun's (``reruns.refuse``)."""
