"""Tile programmes kept between processes as serialized StableHLO (`jax.export`).

JAX's persistent compilation cache skips XLA's compile in a second process, but not tracing the
planner in Python, which is most of what a second `jaxqpso plan` of a few rows spends. With a
folder set (`use_folder`; the CLI sets `$XDG_CACHE_HOME/jaxqpso/exported` unless `--no-cache`),
the first process that plans with a given configuration and tile shape exports the traced tile
programme's stages (`_segment._staged_tile`) there; later processes load them
(milliseconds) instead of tracing them, and the persistent cache then supplies the compiled
executables. A loaded stage is the exported module of the same function, compiled with the
same options, so plans are the same as without it (tested bit for bit by the CLI tests).

A file is named by a hash of everything the programme depends on: the versions of jaxqpso, jax
and jaxlib, the backend, the static configuration, and the shapes, dtypes and tree structure of
the arguments. A file that cannot be read is exported again. Serialization needs the
`flatbuffers` package (the `cli` extra); without it, or with a custom objective (a Python
callable, which has no stable name), planning traces as usual.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
from collections.abc import Callable
from functools import partial
from typing import Any

import jax

_FOLDER: str | None = None
_LOADED: dict[str, Callable] = {}
_UNEXPORTABLE: set[str] = set()
_REGISTERED = False


def use_folder(folder: str | None) -> None:
    """Keep exported tile programmes in `folder` (created when needed); None turns it off."""
    global _FOLDER
    _FOLDER = folder if folder is None or available() else None


def active() -> bool:
    """Whether a folder is set (`use_folder`)."""
    return _FOLDER is not None


def available() -> bool:
    """Whether programmes can be serialized here (`jax.export` needs `flatbuffers`)."""
    return importlib.util.find_spec("flatbuffers") is not None


def _register() -> None:
    global _REGISTERED
    if _REGISTERED:
        return
    from jax import export

    from jaxqpso._exchange import Problem, _State
    from jaxqpso._problem import SegmentProblem
    from jaxqpso._segment import SegmentPlan, _Prepared

    for cls in (SegmentProblem, SegmentPlan, _Prepared, Problem, _State):
        export.register_namedtuple_serialization(cls, serialized_name=f"jaxqpso.{cls.__name__}")
    _REGISTERED = True


def _name(impl: Callable, options: dict | None, args: tuple, tile: int, static: dict) -> str:
    """The file and cache name of a tile programme: what it traces (`impl`, the statics, the
    argument types), the compiler options of its call, and the versions."""
    import jaxlib

    from jaxqpso import __version__

    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = [(tuple(x.shape), str(x.dtype)) for x in leaves]
    text = repr((
        __version__, jax.__version__, jaxlib.__version__, jax.default_backend(), impl.__name__,
        sorted((options or {}).items()), tile, sorted(static.items()), avals, str(tree),
    ))  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def tile_call(
    impl: Callable, compiler_options: dict | None, args: tuple, tile: int, static: dict
) -> Callable | None:
    """A jitted call of the exported programme `impl(*args, **static)` (a stage of the tile
    programme of `tile` segments, `_segment._staged_tile`; `args` may be abstract), loaded from
    the folder or exported into it; None where no folder is set or the configuration has no
    stable name."""
    if _FOLDER is None or any(callable(v) for v in static.values()):
        return None
    name = _name(impl, compiler_options, args, tile, static)
    if name in _LOADED:
        return _LOADED[name]
    if name in _UNEXPORTABLE:
        return None
    from jax import export

    _register()
    path = os.path.join(_FOLDER, name + ".jax-exported")
    exported: Any = None
    try:
        with open(path, "rb") as f:
            exported = export.deserialize(bytearray(f.read()))
    except Exception:  # missing, cut short or from an incompatible build: export again
        exported = None
    if exported is None:
        fn = jax.jit(partial(impl, **static))
        try:
            exported = export.export(fn)(*args)
        except Exception:  # a configuration jax.export cannot serialize: trace as usual
            _UNEXPORTABLE.add(name)
            return None
        try:
            os.makedirs(_FOLDER, exist_ok=True)
            tmp = f"{path}.{os.getpid()}.tmp"
            data = exported.serialize()
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except Exception:  # an unwritable cache, or a tree jax.export cannot serialize
            pass  # plan with the exported programme, without keeping it
    call = jax.jit(exported.call, compiler_options=compiler_options)
    _LOADED[name] = call
    return call
