"""The root of insertkit's bad-input errors: the CLI turns any of them into one line and exit code 2."""


class InsertkitError(Exception):
    """Bad input the user can fix; the message names the field and what would be right."""


class UsageError(InsertkitError, ValueError):
    """A command-line argument or file the user passed is wrong."""
