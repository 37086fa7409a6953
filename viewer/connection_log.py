"""One line per dropped or malformed connection in the viewer's servers' log.

viser serves its page through ``websockets``, whose server logs any connection whose opening
handshake fails (a client that connects and closes, a port scanner, a request that is not
HTTP) as ``opening handshake failed`` with the traceback of every exception in the chain:
about 30 lines on stderr for one dropped connection. :func:`install` puts a filter on that
logger (``websockets.server``) that turns such a record into one line naming the peer and the
cause; every other record passes unchanged. viser itself hides these records once a first
HTTP request has arrived (its ``NoHttpErrors`` filter); ours runs first, so each dropped
connection is said, in one line, before and after.
"""

from __future__ import annotations

import logging

__all__ = ["OneLineHandshakeErrors", "install", "LOGGER_NAME"]

#: The logger of the websockets server (``websockets.asyncio.server``).
LOGGER_NAME = "websockets.server"
HANDSHAKE_FAILED = "opening handshake failed"


def _causes(exc: BaseException | None) -> str:
    """``exc``'s message, then its causes' in brackets, on one line."""
    parts: list[str] = []
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen and len(parts) < 4:
        seen.add(id(exc))
        text = " ".join(str(exc).split()) or type(exc).__name__
        parts.append(text[:200])
        exc = exc.__cause__ or exc.__context__
    return parts[0] + "".join(f" ({p})" for p in parts[1:]) if parts else "unknown cause"


class OneLineHandshakeErrors(logging.Filter):
    """A failed opening handshake logged as one line, a warning: ``viewer: connection from
    HOST:PORT dropped or malformed: <cause> (<its cause>)``, without the traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() != HANDSHAKE_FAILED:
            return True
        exc = record.exc_info[1] if record.exc_info else None
        conn = getattr(record, "websocket", None)
        peer = getattr(conn, "remote_address", None)
        where = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) and len(peer) >= 2 \
            else ""
        record.msg = f"viewer: connection{where} dropped or malformed: {_causes(exc)}"
        record.args = ()
        record.exc_info = None
        record.exc_text = None
        record.stack_info = None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def install() -> OneLineHandshakeErrors:
    """Put the filter on the websockets server's logger (once per process); returns it."""
    logger = logging.getLogger(LOGGER_NAME)
    for f in logger.filters:
        if isinstance(f, OneLineHandshakeErrors):
            return f
    f = OneLineHandshakeErrors()
    # First in line: viser's own filter, added later, would drop the record unseen.
    logger.filters.insert(0, f)
    return f
