"""The one error a command turns into a line on stderr and exit status 2."""


class UsageError(Exception):
    """A problem with the user's arguments or input files.

    Exit status 2; nothing written.
    """
