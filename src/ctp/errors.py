"""User-facing errors: the command line prints them as one line and exits non-zero."""


class CTPError(Exception):
    """A problem with the user's input (a file, a value, an id), stated in one line."""
