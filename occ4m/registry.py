"""Things of one kind by name, each registering itself where it is defined — as LeRobot registers its
policies and processor steps — so that adding a planner backend, an eval method or an executor skill is
adding one module, never a branch in an if/elif chain.

    >>> from occ4m.registry import Registry
    >>> GREETERS: Registry[str] = Registry("greeter")
    >>> GREETERS.add("en", "hello")
    >>> GREETERS.lookup("en")
    'hello'
    >>> GREETERS.lookup("fr")
    Traceback (most recent call last):
    ...
    KeyError: "unknown greeter 'fr'; registered: en"
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")
U = TypeVar("U")


class Registry(dict[str, T]):
    """A dict of registered things (in registration order) that refuses a name twice and names the
    registered ones when asked for an unknown one (with `error`, e.g. the caller's own exception type)."""

    def __init__(self, what: str, error: Callable[[str], Exception] = KeyError) -> None:
        super().__init__()
        self.what = what
        self.error = error

    def add(self, name: str, item: T) -> None:
        if name in self:
            raise ValueError(f"the {self.what} {name!r} is registered twice")
        self[name] = item

    def register(self, name: str) -> Callable[[U], U]:
        """Decorator: register the decorated object as `name` and return it unchanged."""

        def add(item: U) -> U:
            self.add(name, item)  # type: ignore[arg-type]
            return item

        return add

    def lookup(self, name: str) -> T:
        """The thing registered as `name`, or `error` naming the registered ones."""
        try:
            return self[name]
        except KeyError:
            raise self.error(f"unknown {self.what} {name!r}; registered: {', '.join(self)}") from None
