"""Saving and loading msmpc's result objects: one portable ``.npz`` file per result.

A file holds every array field of the result as an ``.npz`` entry and one JSON document
(entry ``__msmpc__``) with the result's type, the format version, the scalar, string and
tuple fields, and the versions of msmpc, numpy and Python that wrote it.  Arrays round-trip
bitwise (dtype and shape kept); ``None`` fields stay ``None``.  Writing is atomic
(:func:`msmpc.io.atomic_path`): an interrupted save leaves the old file or none, never a
truncated one.  :func:`load` refuses, with a :class:`~msmpc.errors.ValidationError` naming
the path, a file that is not an msmpc result, is corrupted, or was written by a newer
format.

Registered types: :class:`~msmpc.Plan` (with its :class:`~msmpc.qp.KKTPoint`),
:class:`~msmpc.ClosedLoopResult`, and the campaign results of :mod:`msmpc.experiments`.
Inside a result, sparse matrices are stored as their CSC arrays (structure fully checked on
reading) and an array held by two fields is stored once.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .errors import ValidationError

__all__ = ["FORMAT_VERSION", "MAX_MEMBER_BYTES", "check_fields", "load", "register", "save"]

#: Version of the file layout; files of a newer version are refused.
FORMAT_VERSION = 1

_META = "__msmpc__"
_TYPES: dict[str, type] = {}


def register(cls: type) -> type:
    """Make the frozen dataclass ``cls`` savable (class decorator); returns ``cls``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls.__name__} is not a dataclass")  # pragma: no cover
    _TYPES[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return cls


#: The modules whose import registers msmpc's own result types (imported by name, on the
#: first save or load: storage is a root utility and imports no layer).
RESULT_MODULES = (
    "msmpc.qp.kkt_point",
    "msmpc.control.plan",
    "msmpc.experiments.loop",
    "msmpc.experiments.campaigns",
    "msmpc.experiments.simulations",
)

#: Type keys recorded by msmpc before its layered layout, and the types they are now.
LEGACY_TYPES = {
    "msmpc.plan.Plan": "msmpc.control.plan.Plan",
    "msmpc.simulate.ClosedLoopResult": "msmpc.experiments.loop.ClosedLoopResult",
    "msmpc.experiments.CampaignResult": "msmpc.experiments.campaigns.CampaignResult",
    "msmpc.experiments.ComparisonResult": "msmpc.experiments.campaigns.ComparisonResult",
    "msmpc.simulations.SimulationCampaignResult": (
        "msmpc.experiments.simulations.SimulationCampaignResult"
    ),
}


def _registered() -> dict[str, type]:
    """Return the registry, msmpc's own result types imported (they register on import)."""
    import importlib

    for name in RESULT_MODULES:
        importlib.import_module(name)
    return _TYPES


def _encode(value: Any, name: str, arrays: dict[str, np.ndarray]) -> Any:
    """JSON description of one field; arrays (also inside lists) go to ``arrays``.

    An array met twice (the same object under two fields) is stored once.  Sparse
    matrices are stored as their CSC arrays, registered dataclasses as their fields.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "O":
            raise ValidationError(f"field {name!r} holds Python objects; cannot be saved")
        for stored, arr in arrays.items():
            if arr is value:
                return {"array": stored}
        arrays[name] = value
        return {"array": name}
    if _is_sparse(value):
        csc = value.tocsc()
        parts = {k: _encode(getattr(csc, k), f"{name}.{k}", arrays)
                 for k in ("data", "indices", "indptr")}  # fmt: skip
        return {"csc": {"shape": [int(n) for n in csc.shape], **parts}}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        key = f"{type(value).__module__}.{type(value).__qualname__}"
        if key not in _TYPES:
            raise ValidationError(f"field {name!r} is a {type(value).__name__}, not savable")
        fields = {f.name: _encode(getattr(value, f.name), f"{name}.{f.name}", arrays)
                  for f in dataclasses.fields(value)}  # fmt: skip
        return {"object": {"type": key, "fields": fields}}
    if value is None or isinstance(value, (bool, str)):
        return {"value": value}
    if isinstance(value, (int, np.integer)):
        return {"int": int(value)}
    if isinstance(value, (float, np.floating)):
        return {"float": repr(float(value))}  # repr: exact, and inf / nan survive
    if isinstance(value, (tuple, list)):
        kind = "tuple" if isinstance(value, tuple) else "list"
        return {kind: [_encode(v, f"{name}.{i}", arrays) for i, v in enumerate(value)]}
    if isinstance(value, dict):
        return {"dict": {str(k): _encode(v, f"{name}.{k}", arrays) for k, v in value.items()}}
    raise ValidationError(
        f"field {name!r} of type {type(value).__name__} cannot be saved (arrays, numbers, "
        "strings, None and tuples / lists / dicts of them can)"
    )


def _decode(spec: Any, arrays: Any, path: Path) -> Any:
    if not isinstance(spec, dict) or len(spec) != 1:
        raise ValidationError(f"{path}: corrupted msmpc file (bad field description {spec!r})")
    ((kind, val),) = spec.items()
    if kind == "array":
        if val not in arrays:
            raise ValidationError(f"{path}: corrupted msmpc file (array {val!r} missing)")
        return arrays[val]
    if kind == "value":
        return val
    if kind == "int":
        return int(val)
    if kind == "float":
        return float(val)
    if kind in ("tuple", "list"):
        items = [_decode(v, arrays, path) for v in val]
        return tuple(items) if kind == "tuple" else items
    if kind == "dict":
        return {k: _decode(v, arrays, path) for k, v in val.items()}
    if kind == "csc":
        return _decode_csc(val, arrays, path)
    if kind == "object":
        return _decode_object(val, arrays, path)
    raise ValidationError(f"{path}: corrupted msmpc file (unknown field kind {kind!r})")


def _is_sparse(value: Any) -> bool:
    """Whether ``value`` is a scipy.sparse matrix or array (scipy imported only if so)."""
    if not type(value).__module__.startswith("scipy.sparse"):
        return False
    import scipy.sparse as sp

    return bool(sp.issparse(value))


def _decode_csc(val: Any, arrays: Any, path: Path) -> Any:
    """Rebuild a CSC matrix, its structure fully checked (an index out of range is refused)."""
    import scipy.sparse as sp

    if not isinstance(val, dict) or set(val) != {"shape", "data", "indices", "indptr"}:
        raise ValidationError(f"{path}: corrupted msmpc file (bad sparse matrix {val!r:.80})")
    parts = [_decode(val[k], arrays, path) for k in ("data", "indices", "indptr")]
    shape = val["shape"]
    if not (isinstance(shape, list) and len(shape) == 2
            and all(isinstance(n, int) and 0 <= n < 2**31 for n in shape)):  # fmt: skip
        raise ValidationError(f"{path}: corrupted msmpc file (sparse shape {shape!r:.80})")
    if not all(isinstance(p, np.ndarray) and p.ndim == 1 for p in parts):
        raise ValidationError(f"{path}: corrupted msmpc file (sparse parts are not vectors)")
    matrix = sp.csc_matrix(tuple(parts), shape=tuple(shape))
    matrix.check_format(full_check=True)  # ValueError: turned into ValidationError by load
    return matrix


def _decode_object(val: Any, arrays: Any, path: Path) -> Any:
    """Rebuild a registered dataclass stored inside a result."""
    if not isinstance(val, dict) or not isinstance(val.get("fields"), dict):
        raise ValidationError(f"{path}: corrupted msmpc file (bad object {val!r:.80})")
    key = val.get("type")
    cls = _TYPES.get(LEGACY_TYPES.get(key, key)) if isinstance(key, str) else None
    if cls is None:
        raise ValidationError(f"{path}: unknown result type {key!r}")
    return _build(cls, {k: _decode(v, arrays, path) for k, v in val["fields"].items()}, path)


def save(obj: Any, path: Any) -> Path:
    """Write the result ``obj`` to ``path`` (``.npz`` appended if missing), atomically.

    Returns the path written.
    """
    from .io import atomic_path, check_writable

    key = f"{type(obj).__module__}.{type(obj).__qualname__}"
    if key not in _registered():
        raise ValidationError(
            f"cannot save a {type(obj).__name__}: savable types are "
            f"{sorted(k.rsplit('.', 1)[1] for k in _TYPES)}"
        )
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    check_writable(path)
    arrays: dict[str, np.ndarray] = {}
    fields = {
        f.name: _encode(getattr(obj, f.name), f.name, arrays) for f in dataclasses.fields(obj)
    }
    meta = {
        "type": key,
        "format": FORMAT_VERSION,
        "fields": fields,
        "versions": {
            "msmpc": __version__,
            "numpy": np.__version__,
            "python": sys.version.split()[0],
        },
    }
    payload = {_META: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
    payload.update({f"a/{k}": v for k, v in arrays.items()})
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **payload)
    return path


#: Largest uncompressed size of one array a file may declare (checked before reading it).
MAX_MEMBER_BYTES = 2**31

#: Largest JSON document (the field table) a file may hold.
MAX_META_BYTES = 2**24


class _Members:
    """The arrays of an open ``.npz``, read only when a field refers to them, size-capped."""

    def __init__(self, data: Any, sizes: dict[str, int], path: Path) -> None:
        self._data, self._sizes, self._path = data, sizes, path

    def __contains__(self, name: Any) -> bool:
        return isinstance(name, str) and f"a/{name}" in self._data.files

    def __getitem__(self, name: str) -> np.ndarray:
        size = self._sizes.get(f"a/{name}.npy", 0)
        if size > MAX_MEMBER_BYTES:
            raise ValidationError(
                f"{self._path}: array {name!r} declares {size} bytes, more than the "
                f"{MAX_MEMBER_BYTES} msmpc.load reads (storage.MAX_MEMBER_BYTES)"
            )
        return self._data[f"a/{name}"]


def load(path: Any) -> Any:
    """Read a result written by :func:`save`; the same type, arrays bitwise equal.

    Untrusted files are safe to open: an array is read only when a field refers to it and
    only after its declared size is checked (:data:`MAX_MEMBER_BYTES`); anything malformed
    — not a zip, no or a corrupted field table, fields of another type — is a
    :class:`~msmpc.errors.ValidationError` naming the path.  A loaded
    :class:`~msmpc.Plan`'s certificate is recomputed from the QP and the point the file
    holds (:meth:`msmpc.Plan.from_saved`), never taken from the file.

    Parameters
    ----------
    path : str or path-like
        A ``.npz`` file written by :func:`save` (or a result's ``.save``).
    """
    path = Path(path)
    if path.is_dir():
        raise ValidationError(f"{path} is a directory: msmpc.load reads one .npz file")
    if not path.is_file():
        raise ValidationError(f"{path}: no such file (msmpc.load reads files written by .save)")
    try:
        with zipfile.ZipFile(path) as zf:
            sizes = {info.filename: info.file_size for info in zf.infolist()}
        if sizes.get(f"{_META}.npy", 0) > MAX_META_BYTES:
            raise ValidationError(f"{path}: corrupted msmpc file (field table too large)")
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as data:  # fh: closed
            if _META not in data.files:  # also when np.load fails half-way
                raise ValidationError(f"{path}: not an msmpc result file (no {_META} entry)")
            meta = json.loads(data[_META].tobytes().decode())
            if not isinstance(meta, dict) or not isinstance(meta.get("fields"), dict):
                raise ValidationError(f"{path}: corrupted msmpc file (no field table)")
            _check_format(meta, path)
            key = meta.get("type")
            cls = _registered().get(LEGACY_TYPES.get(key, key) if isinstance(key, str) else key)
            if cls is None:
                raise ValidationError(f"{path}: unknown result type {meta.get('type')!r}")
            members = _Members(data, sizes, path)
            values = {name: _decode(spec, members, path) for name, spec in meta["fields"].items()}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, UnicodeDecodeError,
            RecursionError, TypeError) as exc:  # fmt: skip
        raise ValidationError(f"{path}: not a readable msmpc result file ({exc})") from exc
    return _build(cls, values, path)


def check_fields(cls: type, values: dict[str, Any], where: str) -> None:
    """Refuse decoded fields that do not fit ``cls``: their types and their arrays' shapes.

    Types are checked against the field annotations (arrays must hold numbers, booleans or
    strings); shapes against the class's ``SAVED_SHAPES``, a mapping of field name to a
    tuple of dimension names — a name binds to the size it first meets, ``"name+1"`` is
    one more, an int is fixed — so the arrays of one result agree with each other.
    """
    import typing

    hints = typing.get_type_hints(cls)
    for name, value in values.items():
        if name in hints and not _fits(value, hints[name]):
            raise ValidationError(
                f"{where}: field {name!r} of {cls.__name__} holds a value of type "
                f"{type(value).__name__!r}, not {_hint_name(hints[name])}; the file is corrupted"
            )
    sizes: dict[str, int] = {}
    for name, dims in getattr(cls, "SAVED_SHAPES", {}).items():
        value = values.get(name)
        if isinstance(value, np.ndarray) and not _shape_fits(value.shape, dims, sizes):
            raise ValidationError(
                f"{where}: field {name!r} of {cls.__name__} has shape {value.shape}, which "
                f"does not fit {tuple(dims)} with {sizes}; the file is corrupted"
            )


def _hint_name(hint: Any) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("numpy.", "np.")


def _fits(value: Any, hint: Any) -> bool:
    """Whether ``value`` fits the annotation ``hint`` (containers: their own type only)."""
    import types
    import typing

    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is np.ndarray:
        return isinstance(value, np.ndarray) and value.dtype.kind in "biufcU"
    if origin is tuple and typing.get_args(hint)[1:] == (Ellipsis,):
        item = typing.get_args(hint)[0]
        return isinstance(value, tuple) and all(_fits(v, item) for v in value)
    if origin is not None:
        return isinstance(value, origin)
    return isinstance(value, hint) if isinstance(hint, type) else True


def _shape_fits(shape: tuple[int, ...], dims: Any, sizes: dict[str, int]) -> bool:
    """Whether ``shape`` fits the named dimensions ``dims`` (binding new names in ``sizes``)."""
    if len(shape) != len(dims):
        return False
    for size, dim in zip(shape, dims, strict=True):
        if isinstance(dim, int):
            if size != dim:
                return False
            continue
        name, _, extra = dim.partition("+")
        offset = int(extra or 0)
        if sizes.setdefault(name, size - offset) != size - offset:
            return False
    return True


def _check_format(meta: dict, path: Path) -> None:
    if not isinstance(meta.get("format"), int) or meta["format"] > FORMAT_VERSION:
        raise ValidationError(
            f"{path}: written in msmpc file format {meta.get('format')!r}, this msmpc reads "
            f"up to {FORMAT_VERSION}; upgrade msmpc"
        )


def _build(cls: type, values: dict, path: Path) -> Any:
    """Build the result from its decoded fields (a missing field with a default takes it).

    A type with a classmethod ``from_saved(fields, where)`` builds itself (a
    :class:`~msmpc.Plan` recomputes its certificate there instead of trusting the file's).
    """
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    required = {
        name for name, f in fields.items()
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }  # fmt: skip
    if not set(values) <= set(fields) or not required <= set(values):
        raise ValidationError(
            f"{path}: the fields {sorted(set(values) ^ set(fields))} do not match "
            f"{cls.__name__}; the file is corrupted or from another msmpc"
        )
    check_fields(cls, values, str(path))
    rebuild = getattr(cls, "from_saved", None)  # a type that re-derives what it states
    try:
        return cls(**values) if rebuild is None else rebuild(values, str(path))
    except ValidationError:
        raise
    except (TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ValidationError(f"{path}: corrupted {cls.__name__} fields ({exc})") from exc
