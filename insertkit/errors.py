"""The root of insertkit's bad-input errors: the CLI turns any of them into one line and exit code 2."""


class InsertkitError(Exception):
    """Bad input the user can fix; the message names the field and what would be right."""


class UsageError(InsertkitError, ValueError):
    """A command-line argument or file the user passed is wrong."""


QUOTE_LIMIT = 80  # characters of a value an error message quotes


def one_line(message: BaseException | str, limit: int = 600) -> str:
    """A message (or an exception's) as one line of at most about `limit` characters: bad input is one
    line even when a library's message spans lines (yaml's marks) or quotes a large value."""
    text = " ".join(str(message).split())
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def quoted(value: object, limit: int = QUOTE_LIMIT) -> str:
    """`repr(value)` for an error message, cut to about `limit` characters: a message quotes what the user
    passed, never megabytes of it (a YAML alias bomb expands to gigabytes). The work is bounded too: nested
    containers are cut by `reprlib` before they are formatted, and an integer too long to print (Python
    refuses beyond 4300 digits) is described by its length."""
    import reprlib

    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 3 * limit:
        try:
            digits = f"{len(str(abs(value)))}"
        except ValueError:  # past Python's 4300-digit limit for str()
            digits = f"about {int(value.bit_length() * 0.30103) + 1}"
        return f"<an integer of {digits} digits>"
    short = reprlib.Repr()  # attributes, not keywords: Python 3.11's Repr takes none
    short.maxlevel, short.maxstring, short.maxother = 3, limit, limit
    short.maxdict = short.maxlist = short.maxtuple = short.maxset = short.maxfrozenset = 6
    text = short.repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."
