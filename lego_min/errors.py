"""The line between the user's mistakes and ours.

A `UserError` is bad input: a file, an option or a value the user gave. Its message names that input, the
problem and the fix, and `lego-min` prints it without a traceback. Everything else that escapes a command
is a bug in lego-min (or a broken installation) and keeps its traceback, so it can be reported and fixed.

`UserError` is a ValueError, so code that catches ValueError for a bad value keeps working; the
subclasses below also keep the built-in type their callers catch (KeyError, RuntimeError, OSError).
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input; the message names the file or option, the problem and the fix."""


class MissingNameError(UserError, KeyError):
    """A name the user asked for (an object, a camera, an episode) is not there; the message lists what is."""

    __str__ = Exception.__str__  # KeyError would print the message in quotes


class NotReadyError(UserError, RuntimeError):
    """An input another step makes does not exist yet; the message names the step to run first."""


class DatasetError(UserError, RuntimeError):
    """A dataset file is missing, truncated or corrupt; the message names the file and the fix."""


class FolderBusyError(UserError, RuntimeError):
    """Another process holds the folder's lock; the message names it."""
