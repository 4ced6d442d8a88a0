"""Progress on stderr for the commands: one rule for when a bar shows and how it behaves.

A bar (tqdm) shows when all of these hold (:func:`shows_bar`): progress is wanted (no
``--no-progress``), the stream is a terminal, tqdm can be imported, and the work is long enough.
On a terminal the bar rewrites its one line in place.  Not on a terminal nothing is rewritten
(no carriage returns in a CI log): :class:`Progress` prints nothing per update, or, when asked
with ``plain_every_s``, one plain line at most that often.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["Progress", "is_terminal", "shows_bar"]


def is_terminal(stream: IO[str] | Any) -> bool:
    """Whether ``stream`` is a terminal (false for a stream without a working ``isatty``)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if callable(isatty) else False
    except (OSError, ValueError):  # a closed or detached stream
        return False


def _tqdm_class() -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


def shows_bar(stream: IO[str] | Any, *, enabled: bool = True, long_enough: bool = True) -> bool:
    """The one rule: a bar shows on ``stream`` when progress is ``enabled``, the work is
    ``long_enough``, ``stream`` is a terminal and tqdm can be imported."""
    return enabled and long_enough and is_terminal(stream) and _tqdm_class() is not None


class Progress:
    """Progress of one piece of work on stderr (or ``stream``), by :func:`shows_bar`'s rule.

    Parameters
    ----------
    total : float
        Amount of work, in ``unit``.
    desc : str
        Label in front of the bar.
    unit : str
        Unit of ``total`` (``"s"``, ``"eval"``).
    enabled : bool
        False for ``--no-progress``: nothing is shown.
    long_enough : bool
        False when the work is too short to be worth a bar.
    stream : file-like, optional
        Where to write (default: ``sys.stderr`` at construction).
    plain_every_s : float, optional
        Not on a terminal: print one plain ``desc: n/total unit`` line at most this often [s of
        wall time]; None prints nothing per update.
    leave : bool
        Keep the finished bar on the terminal.
    bar_format : str, optional
        tqdm's ``bar_format``.
    mininterval : float
        Least time between two redraws of the bar [s].
    """

    def __init__(
        self,
        total: float,
        *,
        desc: str,
        unit: str,
        enabled: bool = True,
        long_enough: bool = True,
        stream: IO[str] | Any = None,
        plain_every_s: float | None = None,
        leave: bool = False,
        bar_format: str | None = None,
        mininterval: float = 0.1,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.total = total
        self.desc = desc
        self.unit = unit
        self.n: float = 0.0
        self._bar: Any = None
        self._plain_every_s = plain_every_s if enabled and long_enough else None
        self._last_plain = time.monotonic()
        if shows_bar(self.stream, enabled=enabled, long_enough=long_enough):
            tqdm = _tqdm_class()
            kwargs: dict[str, Any] = {"bar_format": bar_format} if bar_format is not None else {}
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=leave,
                             dynamic_ncols=True, mininterval=mininterval, **kwargs)

    @property
    def bar(self) -> bool:
        """Whether a bar is shown."""
        return self._bar is not None

    def set(self, n: float, *, postfix: str | None = None) -> None:
        """Set the work done to ``n`` (in ``unit``, clipped to ``total``) and redraw."""
        self.n = min(n, self.total)
        if self._bar is not None:
            self._bar.n = self.n
            if postfix is not None:
                self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.refresh()
        elif self._plain_every_s is not None:
            now = time.monotonic()
            if now - self._last_plain >= self._plain_every_s:
                self._last_plain = now
                tail = f" ({postfix})" if postfix else ""
                print(f"{self.desc}: {self.n:g}/{self.total:g} {self.unit}{tail}", file=self.stream, flush=True)

    def advance(self, k: float, *, postfix: str | None = None) -> None:
        """Add ``k`` to the work done."""
        self.set(self.n + k, postfix=postfix)

    def status(self, text: str) -> None:
        """Show ``text`` as the bar's one line (on a terminal only; bars made with
        ``bar_format="{desc}"`` show nothing else)."""
        if self._bar is not None:
            self._bar.set_description_str(text, refresh=True)

    def write(self, line: str) -> None:
        """Print ``line`` (a status line, not progress) above the bar, or plainly."""
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """Close the bar (idempotent)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
