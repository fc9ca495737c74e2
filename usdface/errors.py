"""The one exception type for errors a user can cause.

The CLI prints ``str(error)`` as a single line and exits non-zero; a message
names the file (when there is one) and the problem, and says how to fix it
where that is not obvious.
"""

from __future__ import annotations

import os


class UsdFaceError(Exception):
    """An error caused by the input (a file, a parameter), not by a bug.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    path : str or os.PathLike, optional
        The file the problem is in; it is put at the front of the message.
    """

    def __init__(self, message: str, path: str | os.PathLike | None = None):
        self.path = None if path is None else os.fspath(path)
        self.message = message
        super().__init__(f"{short_path(self.path)}: {message}" if self.path else message)


class UsdFaceDeprecation(FutureWarning):
    """A name or form usdface still accepts for one release, with the new one to use (shown to users: a
    ``FutureWarning``, which Python shows by default, unlike ``DeprecationWarning``)."""


def deprecated(message: str, stacklevel: int = 1) -> None:
    """Warn (:class:`UsdFaceDeprecation`) that an old name or form was used: ``message`` says which and what to
    use now; ``stacklevel`` counts from the caller (1: the caller's caller is blamed, as ``warnings.warn``'s 2)."""
    import warnings

    warnings.warn(message, UsdFaceDeprecation, stacklevel=stacklevel + 2)


def short_path(path, limit: int = 120) -> str:
    """``path`` for a one-line message: as given, or its start and end around ``...`` when longer than ``limit``."""
    text = os.fsdecode(path) if isinstance(path, bytes) else str(path)
    if len(text) <= limit:
        return text
    keep = (limit - 3) // 2
    return f"{text[:keep]}...{text[-keep:]}"


#: Signals the command line's handler received (:func:`usdface.cli.main`). USD's module loader catches a
#: KeyboardInterrupt raised while it imports a module (``pxr.UsdUtils`` is imported lazily, mid-stage) and goes
#: on, so the runner looks here before it commits a stage and the build before each step.
PENDING_INTERRUPTS: list[int] = []


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt when an interrupt arrived and was swallowed on its way (see above)."""
    if PENDING_INTERRUPTS:
        raise KeyboardInterrupt
