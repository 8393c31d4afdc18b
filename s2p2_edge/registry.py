"""A registry of named extension points (camera backends, message codecs): one small class, so each
extension point registers, looks up and lists its entries the same way.

Entries register in code (:meth:`Registry.register`) or, from an installed package, under the registry's
entry-point group (each entry point is an entry, or a callable returning one). Installed entries are loaded
the first time a name is looked up that nobody registered, or the entries are listed; one that fails to load
is skipped with a warning, so a broken plugin cannot take the built-in entries down with it.
"""

from __future__ import annotations

import logging
import threading
from importlib.metadata import entry_points
from typing import Callable, Generic, TypeVar, cast

log = logging.getLogger(__name__)

T = TypeVar("T")


class Registry(Generic[T]):
    """Entries of type ``entry_type`` by name (``name_of(entry)``), in registration order; thread-safe."""

    def __init__(self, what: str, entry_type: type[T], name_of: Callable[[T], str], group: str | None = None) -> None:
        self.what, self.entry_type, self.name_of, self.group = what, entry_type, name_of, group
        self._lock = threading.RLock()
        self._entries: dict[str, T] = {}
        self._plugins_loaded = group is None

    def register(self, entry: T, *, replace: bool = False) -> T:
        """Add ``entry``; a name already taken is refused unless ``replace``."""
        if not isinstance(entry, self.entry_type):
            raise TypeError(f"a {self.what} must be a {self.entry_type.__name__}, not {type(entry).__name__}")
        name = self.name_of(entry)
        with self._lock:
            if name in self._entries and not replace:
                raise ValueError(f"{self.what} '{name}' is already registered")
            self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        with self._lock:
            self._entries.pop(name, None)

    def get(self, name: str) -> T | None:
        """The entry registered as ``name`` (installed plugins included), or None."""
        with self._lock:
            if name not in self._entries:
                self._load_plugins()
            return self._entries.get(name)

    def entries(self) -> tuple[T, ...]:
        """Every entry (installed plugins included), in registration order."""
        with self._lock:
            self._load_plugins()
            return tuple(self._entries.values())

    def names(self) -> tuple[str, ...]:
        return tuple(self.name_of(e) for e in self.entries())

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for point in entry_points(group=cast(str, self.group)):  # set: else the plugins count as loaded
            try:
                entry = point.load()
                if not isinstance(entry, self.entry_type):
                    entry = entry()
                if not isinstance(entry, self.entry_type):
                    raise TypeError(f"it gave a {type(entry).__name__}, not a {self.entry_type.__name__}")
                name = self.name_of(entry)
                if name in self._entries:
                    log.warning("%s plugin %s: '%s' is already registered; skipped", self.what, point.name, name)
                    continue
                self._entries[name] = entry
            except Exception as err:  # noqa: BLE001 - a third party's code: report it, keep the built-ins
                log.warning(
                    "%s plugin %s (%s) could not be loaded: %s: %s",
                    self.what,
                    point.name,
                    point.value,
                    type(err).__name__,
                    err,
                )
