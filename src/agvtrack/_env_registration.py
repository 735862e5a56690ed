"""Gymnasium learns of ``agvtrack/Tracking-v0`` as soon as both it and agvtrack are imported.

``import agvtrack`` must not import Gymnasium (an optional extra, and a second of start-up for
the command line), and Gymnasium 1.x loads no plugins from package metadata. So the id is
registered whenever Gymnasium is first imported after agvtrack, or at once if it already was:
``gymnasium.make("agvtrack/Tracking-v0")`` then works after a plain ``import agvtrack``. The
registration names its entry points as strings; :mod:`agvtrack.env` is imported only when an
environment is made.

This module sits outside :mod:`agvtrack.env` because importing anything inside that package
runs its ``__init__``, which imports Gymnasium.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from importlib.machinery import ModuleSpec

__all__ = ["ENV_ID", "register", "register_when_gymnasium_is_imported"]

ENV_ID = "agvtrack/Tracking-v0"


def register(gymnasium: ModuleType) -> None:
    """Register :data:`ENV_ID` with ``gymnasium`` unless it is registered already."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="agvtrack.env.tracking:TrackingEnv",
        vector_entry_point="agvtrack.env.vector:TrackingVectorEnv",
        # one seed gives one episode bit for bit
        nondeterministic=False,
    )


class _RegisterAfterImport:
    """A meta path finder: finds ``gymnasium`` with the other finders, and registers the id
    once it has loaded (``importlib.abc`` is not imported for its base class: start-up time)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: ModuleType | None = None,
    ) -> ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        with self._lock:
            if self not in sys.meta_path:
                return None
            # once only: the import below, and any later one, go to the other finders alone
            sys.meta_path.remove(self)
        for finder in sys.meta_path:
            find_spec = getattr(finder, "find_spec", None)
            spec = None if find_spec is None else find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        load = loader.exec_module

        def exec_module(module: ModuleType) -> None:
            load(module)
            register(module)

        # this loader object belongs to this one spec (the path finder makes one per find)
        loader.exec_module = exec_module
        return spec


def register_when_gymnasium_is_imported() -> None:
    """Register :data:`ENV_ID` now if Gymnasium is imported, else when it is first imported."""
    gymnasium = sys.modules.get("gymnasium")
    if gymnasium is not None:
        if hasattr(gymnasium, "register"):  # not while Gymnasium itself is half imported
            register(gymnasium)
        return
    if not any(isinstance(finder, _RegisterAfterImport) for finder in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterImport())
