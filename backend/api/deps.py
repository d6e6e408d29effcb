"""Annotated dependencies: route handlers receive services, never build them."""

from __future__ import annotations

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


SessionsDep = Annotated[SessionService, Depends(_sessions)]
ReachingDep = Annotated[ReachingService, Depends(_reaching)]
SystemDep = Annotated[VergenceSystem, Depends(_system)]
StoreDep = Annotated[Store, Depends(_store)]
