"""The key of a saved program (`pbctune._util._program_cache`): a description of everything tracing sees.

`describe` turns a value into a hashable, process-independent description, by content:

* arrays by dtype, shape, weak type and bytes; Python scalars by type and value (floats in hex);
* functions by module, qualified name, compiled code (by content: `marshal` output depends on
  reference counts, so it differs between processes), closure cells, defaults and the plain-data
  module globals they name; `functools.partial`, bound methods, `jax.jit`/`custom_jvp` wrappers
  and other objects by their parts and attributes;
* pytree definitions by node type and auxiliary data.

What it cannot describe completely raises `Unkeyable`: code and classes outside pbctune and its
pinned libraries (a user's function may call code the key cannot see), C objects whose state
``vars()`` does not show (``slice`` aside), sets (string iteration order differs between
processes), subclasses of containers, cycles. `environment` and `settings` describe the
installation (versions, a hash of pbctune's source files, backend) and the JAX settings.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import sys
import types
from typing import Any, Optional

import jax
import numpy as np
from jax._src.config import trace_context as _trace_context  # what jax.jit keys on; no public name (jax < 0.10)

__all__ = [
    "Unkeyable",
    "describe",
    "describe_treedef",
    "code_hash",
    "aval",
    "environment",
    "settings",
    "SOURCE",
    "source_hash",
]

#: Bumped when the description or the file format changes.
FORMAT = "pbctune-program-v1"
#: Libraries whose functions and classes may appear in a key (their versions are part of it).
_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")
_KEYABLE_ROOTS = frozenset(("pbctune", *_LIBRARIES, "builtins", "math", "operator", "functools"))
_MAX_DEPTH = 60


class Unkeyable(Exception):
    """A value the key cannot describe completely: the call runs without the saved-program layer."""


@functools.lru_cache(maxsize=1)
def environment() -> tuple:
    """The part of every key that describes the installation: versions, pbctune's source, backend and device."""
    versions = []
    for name in _LIBRARIES:
        try:
            versions.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            versions.append((name, None))
    from .._version import __version__

    dev = jax.devices()[0]
    return (FORMAT, __version__, sys.version, tuple(versions), SOURCE, jax.default_backend(), dev.device_kind)


def source_hash() -> Optional[str]:
    """SHA-256 over the path and content of every ``.py`` file of pbctune (None when there are none)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    count = 0
    for dirpath, dirnames, files in os.walk(root):
        dirnames.sort()
        for f in sorted(files):
            if f.endswith(".py"):
                path = os.path.join(dirpath, f)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as fh:
                    h.update(hashlib.sha256(fh.read()).digest())
                count += 1
    return h.hexdigest() if count else None


#: The source as this process imported it (hashed at import, a few milliseconds). A file edited later
#: would give programs traced by the old code the new code's key, so `_write` checks it again and
#: saves nothing once it differs. Without source files (a zipped or bytecode-only install) the layer is off.
SOURCE = source_hash()


def settings() -> tuple:
    """The JAX settings that jax.jit's own cache keys on (its trace context), and equinox's error mode."""
    from equinox import _errors as eqx_errors  # error_if's behaviour is traced into the program

    return (_trace_context(), str(getattr(eqx_errors, "EQX_ON_ERROR", None)))


def _root(obj) -> str:
    mod = getattr(obj, "__module__", None) or ""
    return mod.split(".", 1)[0]


def _const(c) -> Any:
    if isinstance(c, types.CodeType):
        return _code_desc(c)
    if isinstance(c, (tuple, frozenset)):
        items = tuple(_const(x) for x in c)
        return (type(c).__name__, items if isinstance(c, tuple) else tuple(sorted(items, key=repr)))
    if isinstance(c, float):
        return ("f", c.hex())
    return (type(c).__name__, repr(c))


def _code_desc(code: types.CodeType) -> tuple:
    """Compiled code by content (`marshal` output depends on reference counts, so it differs between processes)."""
    return (
        code.co_qualname,
        code.co_firstlineno,
        code.co_code,
        tuple(_const(c) for c in code.co_consts),
        code.co_names,
        code.co_varnames,
        code.co_freevars,
        code.co_cellvars,
        code.co_argcount,
        code.co_kwonlyargcount,
        code.co_flags,
    )


def code_hash(code: types.CodeType) -> str:
    return hashlib.sha256(repr(_code_desc(code)).encode()).hexdigest()


_SCALARS = (type(None), bool, int, str, bytes, complex)


def describe(v, depth: int = 0, seen: Optional[set] = None) -> Any:  # noqa: C901 - one case per kind of value
    """A hashable, process-independent description of ``v`` (raises `Unkeyable`)."""
    if depth > _MAX_DEPTH:
        raise Unkeyable("too deep")
    seen = set() if seen is None else seen
    if isinstance(v, (np.ndarray, np.generic, jax.Array)):  # before float: np.float64 is a float
        try:
            a = np.asarray(v)
        except TypeError as exc:  # e.g. PRNG key arrays
            raise Unkeyable(f"array {type(v).__name__}") from exc
        if a.dtype == object:
            raise Unkeyable("object array")
        weak = bool(getattr(v, "weak_type", False))
        digest = hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
        return ("a", type(v).__name__, a.dtype.str, a.dtype.name, a.shape, weak, digest)
    if type(v) is float:
        return ("f", v.hex())
    if type(v) in _SCALARS:
        return (type(v).__name__, v)
    if isinstance(v, (float, *_SCALARS)):  # a subclass (an IntEnum, a named float): its class and value
        return ("sub", describe(type(v), depth + 1, seen), repr(v))
    if isinstance(v, np.dtype):
        return ("dtype", v.str, v.name)
    if isinstance(v, slice):
        return ("slice", describe((v.start, v.stop, v.step), depth + 1, seen))
    if isinstance(v, range):
        return ("range", v.start, v.stop, v.step)
    if id(v) in seen:
        raise Unkeyable("cycle")
    seen = seen | {id(v)}
    d = depth + 1
    if type(v) in (tuple, list):
        return (type(v).__name__, tuple(describe(x, d, seen) for x in v))
    if isinstance(v, tuple) and hasattr(v, "_fields"):  # a named tuple: its class and fields
        return ("namedtuple", describe(type(v), d, seen), tuple(describe(x, d, seen) for x in v))
    if isinstance(v, (tuple, list)):
        raise Unkeyable(f"sequence {type(v).__qualname__}")
    if isinstance(v, dict):  # in insertion order: a trace may iterate over it
        if type(v) is not dict:
            raise Unkeyable(f"mapping {type(v).__qualname__}")
        return ("dict", tuple((describe(k, d, seen), describe(x, d, seen)) for k, x in v.items()))
    if isinstance(v, (set, frozenset)):  # iteration order of strings differs between processes
        raise Unkeyable("a set")
    if isinstance(v, type):
        if _root(v) not in _KEYABLE_ROOTS:
            raise Unkeyable(f"class {v!r}")
        return ("type", v.__module__, v.__qualname__)
    if isinstance(v, types.FunctionType):
        return _describe_function(v, d, seen)
    if isinstance(v, types.MethodType):
        return ("method", describe(v.__func__, d, seen), describe(v.__self__, d, seen))
    if isinstance(v, functools.partial):
        return ("partial", describe(v.func, d, seen), describe(v.args, d, seen), describe(v.keywords, d, seen))
    if isinstance(v, (types.BuiltinFunctionType, np.ufunc)):
        if _root(v) not in _KEYABLE_ROOTS and not isinstance(v, np.ufunc):
            raise Unkeyable(f"builtin {v!r}")
        return ("builtin", getattr(v, "__module__", None), getattr(v, "__qualname__", v.__name__))
    if isinstance(v, types.ModuleType):
        if _root(v) not in _KEYABLE_ROOTS and v.__name__.split(".", 1)[0] not in _KEYABLE_ROOTS:
            raise Unkeyable(f"module {v.__name__}")
        return ("module", v.__name__)
    wrapped = getattr(v, "__wrapped__", None)
    if wrapped is not None and _root(type(v)) in _KEYABLE_ROOTS:  # jax.jit, jax.custom_jvp and friends
        try:  # a custom_jvp's rule and the like live beside __wrapped__
            # custom_jvp's fun, jvp and nondiff_argnums; not __wrapped__, __doc__ or jit's private _jit_info
            rest = {k: x for k, x in vars(v).items() if not k.startswith("_")}
        except TypeError:  # a C object (jax.jit's PjitFunction): its options do not change the traced program
            rest = {}
        return (
            "wrapped",
            type(v).__module__,
            type(v).__qualname__,
            describe(wrapped, d, seen),
            describe(rest, d, seen),
        )
    return _describe_object(v, d, seen)


def _describe_function(f: types.FunctionType, d: int, seen: set) -> tuple:
    if _root(f) not in _KEYABLE_ROOTS:
        raise Unkeyable(f"function {f.__module__}.{f.__qualname__} is not part of pbctune or its pinned libraries")
    cells = []
    for c in f.__closure__ or ():
        try:
            contents = c.cell_contents
        except ValueError:  # an empty cell
            cells.append(("empty",))
            continue
        cells.append(describe(contents, d, seen))
    glob = []
    g = f.__globals__
    for name in f.__code__.co_names:  # plain-data globals; code, classes and modules are covered by the versions
        if name not in g:
            continue
        x = g[name]
        if isinstance(x, (float, *_SCALARS, np.ndarray, np.generic)) or (
            isinstance(x, tuple) and all(isinstance(y, (float, *_SCALARS)) for y in x)
        ):
            glob.append((name, describe(x, d, seen)))
    return (
        "fn",
        f.__module__,
        f.__qualname__,
        code_hash(f.__code__),
        tuple(cells),
        describe(f.__defaults__, d, seen),
        describe(f.__kwdefaults__, d, seen),
        tuple(glob),
    )


def _describe_object(v, d: int, seen: set) -> tuple:
    cls = type(v)
    if _root(cls) not in _KEYABLE_ROOTS:
        raise Unkeyable(f"object of class {cls.__module__}.{cls.__qualname__}")
    state = []
    if hasattr(v, "__dict__"):
        state.append(("dict", describe(dict(vars(v)), d, seen)))
    declared = [(c, vars(c)["__slots__"]) for c in cls.__mro__ if "__slots__" in vars(c)]
    for c, names in declared:
        for n in (names,) if isinstance(names, str) else names:  # __slots__ = "x" is one slot
            if n in ("__dict__", "__weakref__"):
                continue
            attr = f"_{c.__name__.lstrip('_')}{n}" if n.startswith("__") and not n.endswith("__") else n  # mangled
            state.append((c.__qualname__, n, describe(getattr(v, attr), d, seen) if hasattr(v, attr) else ("unset",)))
    if not hasattr(v, "__dict__") and not declared:
        # instances of a Python class have a __dict__ or declared slots: this is a C type (slice,
        # itemgetter, method-wrapper, iterators, ...), whose state the key cannot see
        raise Unkeyable(f"object of class {cls.__qualname__} has state the key cannot see")
    return ("obj", cls.__module__, cls.__qualname__, tuple(state))


def describe_treedef(t) -> tuple:
    data = t.node_data()
    if data is None:
        return ("*",)
    typ, aux = data
    return (describe(typ), describe(aux), tuple(describe_treedef(c) for c in t.children()))


def aval(x) -> tuple:
    return (tuple(np.shape(x)), np.dtype(x.dtype).str, bool(getattr(x, "weak_type", False)))
