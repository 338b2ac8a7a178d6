"""A tiny name → factory registry used for mechanisms, objectives and resolvers.

A plug-in is one file and one decorator::

    @OBJECTIVES.register("manipulability")
    class Manipulability(Objective): ...

An unknown name raises :class:`~redlink.validation.UnknownNameError` listing every
known name; there is never a silent fallback.
"""

from __future__ import annotations

from typing import Callable, Generic, Iterator, TypeVar

from .validation import UnknownNameError

T = TypeVar("T")


class Registry(Generic[T]):
    """Mapping from a public name to a factory (a class or a function)."""

    def __init__(self, kind: str):
        self.kind = kind
        self._factories: dict[str, Callable[..., T]] = {}

    def register(self, name: str) -> Callable[[Callable[..., T]], Callable[..., T]]:
        def decorator(factory: Callable[..., T]) -> Callable[..., T]:
            if name in self._factories:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._factories[name] = factory
            return factory
        return decorator

    def get(self, name: str) -> Callable[..., T]:
        try:
            return self._factories[name]
        except KeyError:
            raise UnknownNameError(self.kind, name, self._factories) from None

    def create(self, registered_name: str, /, **kwargs) -> T:
        return self.get(registered_name)(**kwargs)

    def names(self) -> list[str]:
        return sorted(self._factories)

    def __contains__(self, name: object) -> bool:
        return name in self._factories

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())
