"""The project's error types.

Every error a user can cause is a :class:`HilError` whose message names the offending value and
what was expected (cantools' "expected X, but got Y"). The command line turns a ``UsageError``
into a one-line message and exit code 2, with no traceback.
"""


class HilError(Exception):
    """Base class for errors that are reported to the user as one line."""

    exit_code = 1


class UsageError(HilError):
    """Bad input: an unknown key, a value out of range, a file that is not what was expected."""

    exit_code = 2


class TooLarge(UsageError):
    """What a command would hold of a recording does not fit the memory budget (half this
    machine's memory). ``foreseen``: said from the part of the file read so far, before the
    budget was reached (the part may not be like the rest)."""

    def __init__(self, message: str, foreseen: bool = False):
        super().__init__(message)
        self.foreseen = foreseen


def expect(condition: bool, name: str, value: object, expected: str) -> None:
    """Raise :class:`UsageError` naming ``name``, ``value`` and ``expected`` unless ``condition``."""
    if not condition:
        raise UsageError(f"{name}: expected {expected}, but got {value!r}")
