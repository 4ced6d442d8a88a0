"""Stand-ins for the CLI tests: a stream that says whether it is a terminal, a far node on
python-can's virtual bus."""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Iterator


class FakeStream(io.StringIO):
    """A text stream whose ``isatty`` answers ``tty``."""

    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


@contextlib.contextmanager
def oil_frames_on_virtual_bus(channel: str) -> Iterator[None]:
    """A far node on the virtual bus ``channel`` sending ``RIG_OIL`` (counted alive counter) about
    every 2 ms until the block ends."""
    import can

    from hisrig.drivers.codec import FrameCodec

    codec = FrameCodec()
    stop = threading.Event()

    def feed() -> None:
        with can.Bus(channel, interface="virtual") as far:
            c = 0
            while not stop.is_set():
                far.send(codec.encode_signals("RIG_OIL", {"oil_temperature": 30.0, "alive_counter": c % 256}))
                c += 1
                time.sleep(0.002)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()
