"""The project's own error type: a message for users that says what and where.

Every message that quotes user data goes through `quote` (or `entry_label` for an
entry's file name), so a value is shown at most QUOTE_LIMIT characters long and on one
line; and every ISTError cuts its own message to MESSAGE_LIMIT characters, so a call
site that forgets cannot echo a whole document (a 1.5 MB manifest on one line).
Warnings for users (accepted but doubtful input) are `ISTWarning`s, printed by
Python's warnings machinery as one line "warning: ..." on stderr.
"""

import json
import os
import warnings

QUOTE_LIMIT = 80          # characters of one quoted value
MESSAGE_LIMIT = 1000      # characters of a whole message
PATH_LIMIT = 300          # characters of a file's path


def clip(text, limit=MESSAGE_LIMIT):
    """text cut to about `limit` characters, keeping its start and end and saying how much
    was left out."""
    text = str(text)
    if len(text) <= limit:
        return text
    tail = limit // 5
    return f"{text[:limit - tail]} ...[{len(text) - limit} characters cut]... {text[-tail:]}"


def _render(value):
    """value as JSON (strings in double quotes, control characters escaped); repr when it
    is not JSON; a placeholder for a structure too deep to render."""
    try:
        return json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):
        pass
    except RecursionError:
        return f"<{type(value).__name__} nested too deep to show>"
    try:
        return repr(value)
    except RecursionError:
        return f"<{type(value).__name__} nested too deep to show>"


def _printable(text):
    """Lone surrogates (undecodable file names) as \\udcxx escapes: printable anywhere."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def quote(value, limit=QUOTE_LIMIT):
    """User data as a message shows it: JSON-like, one line, at most `limit` characters
    (then '...' and the full length)."""
    text = _printable(_render(value))
    if len(text) > limit:
        text = f"{text[:limit]}... ({len(text)} characters)"
    return text


def name(text, limit=QUOTE_LIMIT):
    """A file or entry name as a message shows it: as is when it is short and plain text,
    else quoted (escaped, cut) like any other user value."""
    text = str(text)
    if len(text) <= limit and text.isprintable():
        return _printable(text)
    return quote(text, limit)


def path_name(path, limit=PATH_LIMIT):
    """A file's path as a message shows it (name): whole up to PATH_LIMIT characters."""
    return name(os.fspath(path), limit)


class ISTError(Exception):
    """A user-facing error. The message names the file, the entry and the problem; it is
    cut to MESSAGE_LIMIT characters whatever the call site passes."""

    def __init__(self, *args):
        if len(args) == 1 and isinstance(args[0], str):
            args = (clip(args[0]),)
        super().__init__(*args)


class CaptureError(ISTError):
    """A capture on disk is malformed or unreadable."""

    def __init__(self, file, problem, entry=None):
        self.file, self.problem, self.entry = str(file), clip(problem), entry
        shown = path_name(self.file)
        where = shown if entry is None else f"{shown}, {entry}"
        super().__init__(f"{where}: {self.problem}")


class ISTWarning(UserWarning):
    """Input accepted, but the user should know (e.g. lights at grazing incidence)."""


def warn(message):
    """Warn the user once with one line 'warning: ...' on stderr (warnings machinery:
    tests can catch it, a caller can filter ISTWarning)."""
    warnings.warn(ISTWarning(clip(message)), stacklevel=3)


_format_warning = warnings.formatwarning


def _format(message, category, filename, lineno, line=None):
    if isinstance(category, type) and issubclass(category, ISTWarning):
        return f"warning: {message}\n"
    return _format_warning(message, category, filename, lineno, line)


warnings.formatwarning = _format


def entry_label(index, name_):
    """How an image entry is named in messages: 'entry 3 (images/0003.exr)'."""
    return f"entry {index} ({name(name_)})"
