"""Ctrl-C and SIGTERM end a command with one line, never a traceback.

`lego-min` (lego_min.cli) turns SIGTERM into `Interrupted` and prints one line for it and for Ctrl-C, with exit
status 128 + the signal's number (130, 143), as a shell does. What a command had finished is already on disk (each
command writes its unit of work as it finishes it), so the line only says how to continue.

A loop that must not stop half-way through a step (training: a half-applied optimizer step would break a bit-exact
`--resume`) holds `StopAtStepEnd`: the signal sets a flag, the loop checks it after each step, writes what it has
and raises `Interrupted` with its own message.
"""

from __future__ import annotations

import signal


class Interrupted(BaseException):
    """The command was stopped by a signal; the message says what was kept and how to continue."""

    def __init__(self, message: str = "", signum: int = signal.SIGINT):
        super().__init__(message)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return 128 + int(self.signum)

    @property
    def signal_name(self) -> str:
        return "Ctrl-C" if self.signum == signal.SIGINT else signal.Signals(self.signum).name


def raise_on_sigterm() -> None:
    """From now on SIGTERM raises Interrupted in the main thread, as SIGINT raises KeyboardInterrupt."""
    def _raise(signum, _frame):
        raise Interrupted(signum=signum)

    signal.signal(signal.SIGTERM, _raise)


class StopAtStepEnd:
    """`with StopAtStepEnd() as stop: for step ...: ...; if stop.signum: save; raise Interrupted(...)`.
    Outside the main thread (where signals cannot be caught), or with enabled=False, it does nothing."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.signum: int | None = None
        self._old: dict = {}

    def _handle(self, signum, _frame):
        self.signum = signum

    def __enter__(self):
        if not self.enabled:
            return self
        try:
            self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:  # not the main thread
            self._old = {}
        return self

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)
        return False
