"""Fixtures of the export tests: a study database with a recorded session, and unzipping."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

from tests.export.recordings import Fixture, build_study


@pytest.fixture
def fx(tmp_path: Path) -> Iterator[Fixture]:
    fixture = build_study(tmp_path)
    yield fixture
    fixture.store.close()


def unzip(chunks: Iterable[bytes]) -> dict[str, bytes]:
    """The archive's files by path below its top folder (the archive must be a valid ZIP)."""
    data = b"".join(chunks)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert z.testzip() is None
        names = z.namelist()
        assert len(names) == len(set(names)), "a path occurs twice"
        roots = {n.split("/", 1)[0] for n in names}
        assert len(roots) == 1, roots
        return {n.split("/", 1)[1]: z.read(n) for n in names}
