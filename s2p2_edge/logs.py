"""The command line's logging: the library logs through :mod:`logging` (``log = logging.getLogger(__name__)``
in each module, never ``print``); the ``s2p2-edge`` program shows it on stderr, one line per record.

The level is warnings and up unless ``--log-level`` or ``$S2P2_LOG_LEVEL`` says otherwise (debug, info,
warning, error). Under systemd, when stderr is the journal's stream (``$JOURNAL_STREAM`` names it), each line
starts with its syslog priority (``<4>`` for a warning, ``<3>`` for an error) and carries no timestamp:
journald files it at that priority (``journalctl -p warning -u s2p2-edge``) and adds its own time.
"""

from __future__ import annotations

import logging
import os
import sys

LEVELS = ("debug", "info", "warning", "error")
#: syslog priorities (sd-daemon(3)) by logging level, highest level first.
_PRIORITY = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6), (logging.DEBUG, 7))
ENV_LEVEL = "S2P2_LOG_LEVEL"


class JournalFormatter(logging.Formatter):
    """``<priority>logger: message``, for journald's stream (SyslogLevelPrefix, its default)."""

    def format(self, record: logging.LogRecord) -> str:
        priority = next((p for level, p in _PRIORITY if record.levelno >= level), 7)
        text = super().format(record)
        return "\n".join(f"<{priority}>{line}" for line in text.splitlines() or [""])


def to_journal(stream) -> bool:
    """Whether ``stream`` is the journal's (systemd sets ``$JOURNAL_STREAM`` to its device:inode)."""
    value = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(v) for v in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (device, inode)


def parse_level(text: str | None) -> int | None:
    """A level name (case-insensitive) -> its logging level; None for None or ''."""
    if not text:
        return None
    name = text.strip().lower()
    if name not in LEVELS:
        raise ValueError(f"unknown log level {text!r}; use one of {', '.join(LEVELS)}")
    return getattr(logging, name.upper())


def configure(level: int | None = None, stream=None) -> logging.Handler | None:
    """Set up the program's logging once (a process that configured logging itself keeps its own): a handler
    on ``stream`` (stderr) with the journal's or the terminal's format. ``level`` default: ``$S2P2_LOG_LEVEL``,
    else warnings. A bad ``$S2P2_LOG_LEVEL`` is said once and ignored. Returns the handler (None when logging
    was already configured)."""
    root = logging.getLogger()
    if root.handlers:
        return None
    stream = sys.stderr if stream is None else stream
    handler = logging.StreamHandler(stream)
    if to_journal(stream):
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    env_problem = None
    if level is None:
        try:
            level = parse_level(os.environ.get(ENV_LEVEL))
        except ValueError as err:
            env_problem = f"${ENV_LEVEL}: {err}"
    root.setLevel(level if level is not None else logging.WARNING)
    if env_problem:
        logging.getLogger(__name__).warning("%s; showing warnings and up", env_problem)
    return handler


def set_level(level: int) -> None:
    logging.getLogger().setLevel(level)
