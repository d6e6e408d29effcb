"""Annotated dependencies: route handlers receive services, never build them."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

from backend.runtime.reaching import ReachingService
from backend.runtime.sessions import SessionService
from backend.runtime.system import VergenceSystem
from backend.study.store import Store


def _system(request: Request) -> VergenceSystem:
    system: VergenceSystem = request.app.state.system
    return system


def _store(request: Request) -> Store:
    store: Store = request.app.state.store
    return store


def _reaching(request: Request) -> ReachingService:
    service: ReachingService = request.app.state.reaching
    return service


def _sessions(request: Request) -> SessionService:
    service: SessionService = request.app.state.sessions
    return service


def _data_dir(request: Request) -> Path:
    """Where the database (by default) and the recordings live: the console's settings."""
    data_dir: Path = request.app.state.settings.data_dir
    return data_dir


DataDirDep = Annotated[Path, Depends(_data_dir)]
SessionsDep = Annotated[SessionService, Depends(_sessions)]
ReachingDep = Annotated[ReachingService, Depends(_reaching)]
SystemDep = Annotated[VergenceSystem, Depends(_system)]
StoreDep = Annotated[Store, Depends(_store)]
