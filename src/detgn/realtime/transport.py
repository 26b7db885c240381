"""The transports of ``detgn serve``: a Zenoh session (``eclipse-zenoh``, imported when one is opened) and
the inbox where received frames wait for the predictor.

Received frames go into an :class:`Inbox` from the transport's thread (Zenoh's callback, the stdin
reader). A live source that outruns the predictor loses its oldest waiting frames (counted as dropped),
so a forecast is always made from a recent frame; a pipe on stdin waits instead (nothing is dropped:
a file can be read faster than real time).
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    import zenoh


@dataclass(frozen=True)
class Received:
    """One frame as it arrived: the payload, when (``time.monotonic()``, s), and its arrival index."""

    payload: bytes | str
    received_s: float
    index: int


class Inbox:
    """Frames waiting for the predictor, at most ``size``; :meth:`close` marks the end of the input."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"queue size must be >= 1, got {size}")
        self.size = size
        self._items: deque[Received] = deque()
        self._cond = threading.Condition()
        self.received = 0
        """Frames put so far."""
        self.dropped = 0
        """Frames dropped unread because newer ones were waiting (``put(..., wait=False)``)."""
        self.first_s = self.last_s = float("nan")
        """When the first and the latest frame arrived (``time.monotonic()``)."""
        self.closed = False

    def put(self, payload: bytes | str, wait: bool = False) -> None:
        """Add a frame, stamped now; when full, drop the oldest waiting one, or (``wait``) wait for room."""
        now = time.monotonic()
        with self._cond:
            if wait:
                self._cond.wait_for(lambda: len(self._items) < self.size)
            elif len(self._items) >= self.size:
                self._items.popleft()
                self.dropped += 1
            self._items.append(Received(payload, now, self.received))
            self.received += 1
            if self.received == 1:
                self.first_s = now
            self.last_s = now
            self._cond.notify_all()

    def close(self) -> None:
        """No more frames will come (the waiting ones are still read)."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def get(self, timeout_s: float) -> Received | None:
        """The oldest waiting frame, or None after ``timeout_s`` without one (or once closed and empty)."""
        with self._cond:
            self._cond.wait_for(lambda: self._items or self.closed, timeout=timeout_s)
            if not self._items:
                return None
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    @property
    def rate_hz(self) -> float:
        """The mean input rate so far (Hz; NaN before two frames)."""
        with self._cond:
            span = self.last_s - self.first_s
            return (self.received - 1) / span if self.received > 1 and span > 0 else float("nan")

    @property
    def finished(self) -> bool:
        """Closed, and every frame read."""
        with self._cond:
            return self.closed and not self._items


MAX_LINE_CHARS = 1 << 20
"""The longest pose message read, characters (a 100-joint frame with context is under 20 kB): a longer
stdin line is skipped unread and a longer Zenoh payload refused before it is parsed."""


class TooLongLine(str):
    """What the inbox receives for a stdin line over :data:`MAX_LINE_CHARS`: its length as text (the line
    itself was skipped); the reader refuses it."""


def read_lines(stream: TextIO, inbox: Inbox) -> threading.Thread:
    """Start a daemon thread putting each non-empty line of ``stream`` into ``inbox`` (waiting for room),
    closing it at the end of the stream; a line over :data:`MAX_LINE_CHARS` is read past in bounded chunks
    and put as a :class:`TooLongLine`."""

    def run() -> None:
        try:
            while line := stream.readline(MAX_LINE_CHARS + 1):
                if len(line) > MAX_LINE_CHARS and not line.endswith("\n"):
                    size = len(line)
                    while (rest := stream.readline(MAX_LINE_CHARS + 1)) and not rest.endswith("\n"):
                        size += len(rest)
                    inbox.put(TooLongLine(size + len(rest)), wait=True)
                elif line.strip():
                    inbox.put(line, wait=True)
        finally:
            inbox.close()

    thread = threading.Thread(target=run, name="detgn-serve-stdin", daemon=True)
    thread.start()
    return thread


def zenoh_config(
    listen: Sequence[str] = (), connect: Sequence[str] = (), multicast: bool = True, path: Path | None = None
) -> zenoh.Config:
    """A ``zenoh.Config`` in peer mode: the file ``path`` (a Zenoh JSON5 config) if given, with
    ``listen``/``connect`` endpoints (e.g. ``tcp/127.0.0.1:7447``) and multicast scouting set on top
    (``multicast=False`` also turns gossip off: then only the given endpoints are reached).

    Raises:
        ImportError: no eclipse-zenoh. ValueError: an unreadable file or a malformed endpoint.
    """
    try:
        import zenoh
    except ImportError as err:
        raise ImportError('detgn serve on Zenoh needs eclipse-zenoh: pip install "detgn[live]"') from err
    try:
        conf = zenoh.Config.from_file(str(path)) if path is not None else zenoh.Config()
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if not multicast:
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/gossip/enabled", "false")
    except zenoh.ZError as err:
        raise ValueError(f"Zenoh config: {err}") from None
    return conf


class ZenohLink:
    """One Zenoh session: CDR publishers by key and a subscription of raw payloads.

    Args:
        config: a ``zenoh.Config`` (:func:`zenoh_config`).
    Raises:
        OSError: the session does not open (e.g. a listen port in use).
    """

    def __init__(self, config: zenoh.Config) -> None:
        import zenoh

        self._zenoh = zenoh
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as err:
            raise OSError(f"Zenoh session: {err}") from None
        self.publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber] = []

    def declare(self, keys: Sequence[str]) -> None:
        """Declare the CDR publishers of ``keys`` (before the threads that :meth:`publish` start)."""
        for key in keys:
            if key not in self.publishers:
                self.publishers[key] = self.session.declare_publisher(
                    key, encoding=self._zenoh.Encoding.APPLICATION_CDR
                )

    def publish(self, key: str, payload: bytes) -> None:
        """Put CDR bytes on ``key``, one of the declared ones."""
        self.publishers[key].put(payload)

    def subscribe(self, key: str, on_payload: Callable[[bytes], None]) -> None:
        """Call ``on_payload(bytes)`` (from Zenoh's thread) for every sample on ``key``."""
        self._subscribers.append(
            self.session.declare_subscriber(key, lambda sample: on_payload(sample.payload.to_bytes()))
        )

    def close(self) -> None:
        self.session.close()
