"""User-facing errors.

Raise :class:`RsvError` (or a subclass) for any problem caused by the user's input: a corrupt file,
an impossible grid, a bad definition. Its message is one line that names the problem and the fix.
The command line prints it without a traceback and exits with status 2.
"""


class RsvError(ValueError):
    """A problem with the user's input; the message names the problem and the fix."""


class DefinitionError(RsvError):
    """An invalid phantom or scenario definition; the message names the offending field."""


class FileFormatError(RsvError):
    """A file that cannot be read as the format it claims (truncated, corrupt, inconsistent)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived while a long command ran (see ``studies.executors.sigterm_interrupts``);
    the command line prints one line and exits with status 143."""
