"""Operating-system tuning of the recording threads: real-time scheduling and the interpreter's
thread switch interval."""

from __future__ import annotations

import logging
import os
import sys
import threading
from typing import ClassVar

__all__ = ["SwitchInterval", "set_realtime_priority"]

log = logging.getLogger(__name__)


def set_realtime_priority(priority: int | None, what: str = "this thread") -> bool:
    """The calling thread to ``SCHED_FIFO`` at ``priority`` (None: back to ``SCHED_OTHER``).

    Linux only, needs CAP_SYS_NICE; returns False (and logs a warning) when refused.
    """
    try:
        if priority is None:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        else:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, OSError) as err:
        log.warning("%s: real-time priority %s refused (%s); running at normal priority", what, priority, err)
        return False
    return True


class SwitchInterval:
    """A lowered :func:`sys.setswitchinterval` shared by the running writers (refcounted)."""

    _lock: ClassVar[threading.Lock] = threading.Lock()
    _active: ClassVar[list[float]] = []
    _saved: ClassVar[float | None] = None

    def __init__(self, interval_s: float) -> None:
        self._interval = float(interval_s)
        self._released = False
        cls = type(self)
        with cls._lock:
            if not cls._active:
                cls._saved = sys.getswitchinterval()
            cls._active.append(self._interval)
            sys.setswitchinterval(min(min(cls._active), cls._saved or self._interval))

    def release(self) -> None:
        """Undo this writer's share; the original interval returns with the last writer."""
        if self._released:
            return
        self._released = True
        cls = type(self)
        with cls._lock:
            cls._active.remove(self._interval)
            if cls._active:
                sys.setswitchinterval(min(min(cls._active), cls._saved or 0.005))
            elif cls._saved is not None:
                sys.setswitchinterval(cls._saved)
                cls._saved = None
