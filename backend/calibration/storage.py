"""The calibration file format: an ``.npz`` archive of plain arrays plus JSON metadata.

No pickle anywhere: arrays are loaded with ``allow_pickle=False`` and the metadata is a
UTF-8 JSON document stored as a uint8 array named ``meta.json``. The metadata carries
``format`` (``FORMAT``), ``version`` (``VERSION``) and ``method``; anything else about the
file that is wrong (not a zip, not ours, a newer version, a missing array) raises
``CalibrationError`` with a message saying what to do.
"""

from __future__ import annotations

import io
import json
import zipfile
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.errors import CalibrationError

FORMAT = "vergence.calibration"
VERSION = 1
_META = "meta.json"


def pack(meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> bytes:
    """Serialise metadata and float/int arrays to bytes (compressed npz)."""
    if _META in arrays:
        raise CalibrationError(f"array name {_META!r} is reserved")
    header = {"format": FORMAT, "version": VERSION, **meta}
    blob = np.frombuffer(json.dumps(header, allow_nan=False, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    buf = io.BytesIO()
    clean: dict[str, NDArray[Any]] = {}
    for name, a in arrays.items():
        arr = np.asarray(a)
        if arr.dtype == object:
            raise CalibrationError(f"array {name!r} has dtype object, which the format does not store")
        clean[name] = arr
    save: Any = np.savez_compressed  # NumPy's stub mistypes **arrays against allow_pickle
    save(buf, **{_META: blob}, **clean)
    return buf.getvalue()


def unpack(
    data: bytes, expected_methods: tuple[str, ...] | None = None
) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """Metadata and arrays from ``pack``'s bytes; ``CalibrationError`` on anything else."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CalibrationError("a calibration must be given as bytes")
    raw = bytes(data)
    if not raw.startswith(b"PK"):
        raise CalibrationError(
            "this is not a Vergence calibration file (not an npz archive); fit a new one with `vergence calibration fit`"
        )
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            names = list(npz.files)
            if _META not in names:
                raise CalibrationError(
                    "this archive is not a Vergence calibration (no meta.json); fit a new one"
                )
            meta_bytes = npz[_META].tobytes()
            arrays = {n: np.array(npz[n]) for n in names if n != _META}
    except CalibrationError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise CalibrationError(f"the calibration file is corrupt ({exc}); fit a new one") from exc
    try:
        meta = json.loads(meta_bytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"the calibration's metadata is corrupt ({exc}); fit a new one") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CalibrationError("this archive is not a Vergence calibration (wrong format tag); fit a new one")
    version = meta.get("version")
    if not isinstance(version, int) or version < 1:
        raise CalibrationError(f"the calibration has an invalid version {version!r}; fit a new one")
    if version > VERSION:
        raise CalibrationError(
            f"the calibration is format version {version}, newer than this Vergence reads ({VERSION}); upgrade Vergence"
        )
    method = meta.get("method")
    if expected_methods is not None and method not in expected_methods:
        raise CalibrationError(
            f"unknown calibration method {method!r}; expected one of {', '.join(expected_methods)}"
        )
    return meta, arrays


def require(arrays: dict[str, NDArray[Any]], name: str, shape: tuple[int | None, ...]) -> NDArray[np.float64]:
    """The float array ``name`` with the given shape (None: any size on that axis)."""
    if name not in arrays:
        raise CalibrationError(
            f"the calibration file lacks the array {name!r}; it is corrupt or foreign, fit a new one"
        )
    a = arrays[name]
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        raise CalibrationError(
            f"array {name!r} has shape {a.shape}, expected {shape}; the file is corrupt, fit a new one"
        )
    if not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
        raise CalibrationError(f"array {name!r} is not numeric; the file is corrupt, fit a new one")
    out = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise CalibrationError(f"array {name!r} holds non-finite values; the file is corrupt, fit a new one")
    return out
