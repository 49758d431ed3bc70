"""The project's own error type: a message for users that says what and where."""


class ISTError(Exception):
    """A user-facing error. The message names the file, the entry and the problem."""


class CaptureError(ISTError):
    """A capture on disk is malformed or unreadable."""

    def __init__(self, file, problem, entry=None):
        self.file, self.problem, self.entry = str(file), problem, entry
        where = self.file if entry is None else f"{self.file}, {entry}"
        super().__init__(f"{where}: {problem}")


def entry_label(index, name):
    """How an image entry is named in messages: 'entry 3 (images/0003.exr)'."""
    return f"entry {index} ({name})"
