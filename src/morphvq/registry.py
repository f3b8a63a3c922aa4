"""Named methods of one kind (transfer, combine, surface mode, mesh format), in one place.

Config validation, the command line's ``choices`` and the docs all read a kind's registry,
so adding a method is one decorated function::

    @TRANSFERS.register("my_transfer", "what it does, in one line")
    def _my_transfer(template, mapped, context): ...
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

__all__ = ["Registry"]


class Registry(Mapping[str, Any]):
    """A name -> implementation table with a one-line description per entry.

    Parameters
    ----------
    kind : str
        What the names are, for error messages ("transfer", "combine method").
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Any] = {}
        self._descriptions: dict[str, str] = {}

    def register(self, name: str, description: str = "", value: Any = None):
        """Register ``value`` under ``name``; without ``value``, a decorator.

        Raises
        ------
        ValueError
            The name is taken.
        """

        def add(entry: Any) -> Any:
            if name in self._entries:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self._entries[name] = entry
            self._descriptions[name] = description
            return entry

        return add if value is None else add(value)

    def unregister(self, name: str) -> None:
        """Remove an entry (tests that register a temporary method)."""
        self._entries.pop(name, None)
        self._descriptions.pop(name, None)

    def check(self, name: str) -> str:
        """``name`` if registered, else a ValueError listing the choices."""
        if name not in self._entries:
            raise ValueError(f"{self.kind} {name!r} is not one of {self.choices_text()}")
        return name

    def choices(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def choices_text(self) -> str:
        return ", ".join(map(repr, self._entries))

    def describe(self) -> str:
        """One line per entry, for help texts and docs."""
        return "; ".join(f"{name}: {text}" for name, text in self._descriptions.items() if text)

    def __getitem__(self, name: str) -> Any:
        return self._entries[self.check(name)]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {self.choices_text()})"


Function = Callable[..., Any]
