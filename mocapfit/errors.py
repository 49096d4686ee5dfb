"""The one error type the project raises for bad input or failed work."""


class MocapfitError(Exception):
    """Any failure a user can act on; the CLI prints its message as one line."""


class InputError(MocapfitError):
    """Bad input, located by file and (where known) line or field.

    ``str(err)`` is ``"PATH:LINE: MESSAGE"`` (or ``"PATH: FIELD: MESSAGE"``).
    """

    def __init__(self, message, path=None, line=None, field=None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        if field is not None:
            where = f"{where}: {field}"
        super().__init__(f"{where}: {message}")


class MissingExtraError(MocapfitError):
    """An optional dependency is not installed; names the extra that brings it."""

    def __init__(self, what, extra, module):
        # mocapfit is installed from its clone: the extra is named the way that works there.
        super().__init__(
            f"{what} needs the '{module}' package: run pip install -e '.[{extra}]' in the mocapfit clone"
        )


class MissingFileError(InputError, FileNotFoundError):
    """An input file that does not exist: an InputError (one line from the CLI) that
    Python code may catch as the FileNotFoundError it is."""

    def __init__(self, message, path=None, line=None, field=None):
        super().__init__(message, path, line, field)
        self.errno, self.strerror, self.filename = 2, message, self.path  # ENOENT, as open() says

    __str__ = Exception.__str__  # OSError's would be "[Errno 2] ...": keep "PATH: MESSAGE"
