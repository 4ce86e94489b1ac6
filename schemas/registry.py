"""Classes (or functions) registered by kind and imported on first use, so that a process pays
only for the kinds it runs: a worker that runs ES trials never imports the camera's OpenCV or
the DMP's SciPy, and every process of a stack starts in less CPU."""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

T = TypeVar("T")


class LazyRegistry(Mapping[str, T], Generic[T]):
    """kind -> object, from `"module:name"` paths; a kind's module is imported when the kind
    is first looked up (an unknown kind raises KeyError, as a dict would)."""

    def __init__(self, paths: dict[str, str]) -> None:
        self._paths = dict(paths)
        self._loaded: dict[str, T] = {}

    def __getitem__(self, kind: str) -> T:
        if kind not in self._loaded:
            module, _, name = self._paths[kind].partition(":")
            self._loaded[kind] = getattr(importlib.import_module(module), name)
        return self._loaded[kind]

    def __iter__(self) -> Iterator[str]:
        return iter(self._paths)

    def __len__(self) -> int:
        return len(self._paths)
