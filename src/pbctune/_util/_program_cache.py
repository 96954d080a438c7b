"""Traced programs kept across processes with `jax.export`, so that a second run skips tracing.

JAX's persistent compilation cache (`pbctune._config`) saves XLA's compilation, but every new
process still *traces* each program in Python before it can look the compilation up, and tracing
is most of a warm run (a warm ``pbctune certify --model pera`` spent about 85 % of its time there).
`cached_jit` replaces `equinox.filter_jit` where a program is called from outside any trace: the
first process exports the traced program (StableHLO) to ``<cache folder>/exports``; later
processes deserialize it and call it, and XLA's compilation comes from the persistent cache.

Soundness of the key
--------------------
A saved program is reused only under a key that determines the traced program completely. The key
is the SHA-256 of a canonical description of everything tracing can see:

* the Python version, the versions of jax, jaxlib, equinox, diffrax, optimistix, lineax and
  numpy, a hash of every source file of the installed pbctune, the backend and device kind, and
  the JAX settings that change tracing (x64, matmul precision, dtype promotion, rank promotion);
* the function (its module, qualified name and compiled code);
* the argument tree: every node's type and auxiliary data, every array's shape, dtype and weak
  type, and every static (non-array) value by content, recursively: functions by module,
  qualified name, compiled code, closure cells, defaults and the plain-data module globals they
  name; `functools.partial` objects by function and arguments; other objects by type and
  attributes; numpy arrays by their bytes.

A value that cannot be described this way (a function or class from outside pbctune and the
libraries above, such as a user's own model file; an object with hidden state; a cycle) makes the
call *unkeyable*, and it runs through `equinox.filter_jit` as before. Code outside pbctune is not
keyable because a user's function may call other user code the key cannot see. A saved file that
cannot be read is deleted and the program traced again. Programs that jax.export cannot save
(host callbacks, outputs that are not arrays) also run through `equinox.filter_jit`.

The cache is off with the compilation cache (``PBCTUNE_CACHE_DIR=off``), and
``PBCTUNE_PROGRAM_CACHE=off`` turns off this layer alone.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import os
import sys
import tempfile
import threading
import types
from collections import Counter
from typing import Any, Callable, Optional

import equinox as eqx
import jax
import numpy as np
from jax._src.config import trace_context as _trace_context  # what jax.jit keys on; no public name (jax < 0.10)
from jax._src.core import trace_state_clean as _trace_state_clean  # no public name; jax is pinned < 0.10
from jax.core import Tracer

from .._config import OFF_VALUES, cache_dir
from .._errors import PbcError

__all__ = ["cached_jit", "host_call", "on_host", "program_folder", "program_stats", "programs_enabled", "PROGRAM_ENV"]

#: Environment variable that turns the saved-program layer off (``off``) while the compilation cache stays on.
PROGRAM_ENV = "PBCTUNE_PROGRAM_CACHE"
#: Bumped when the key or the file format changes.
_FORMAT = "pbctune-program-v1"
_SUFFIX = ".jaxexport"
_UNSAVABLE = ".unsavable"
#: Libraries whose functions and classes may appear in a key (their versions are part of it).
_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")
_KEYABLE_ROOTS = frozenset(("pbctune", *_LIBRARIES, "builtins", "math", "operator", "functools"))
_MAX_DEPTH = 60
#: What each call found, per function: ``loaded``, ``exported``, ``unkeyable: why``, ``not exportable: why`` (for
#: tests and benchmarks).
STATS: Counter = Counter()


class _Unkeyable(Exception):
    """A value the key cannot describe completely: the call runs without the saved-program layer."""


def programs_enabled() -> bool:
    """False when `PROGRAM_ENV` turns the saved-program layer off."""
    return os.environ.get(PROGRAM_ENV, "").strip().lower() not in OFF_VALUES


def program_folder() -> Optional[str]:
    """The folder of saved programs, or None when the layer is off."""
    if not programs_enabled() or _SOURCE is None:
        return None
    folder = cache_dir()
    return None if folder is None else os.path.join(folder, "exports")


def program_stats(folder: Optional[str] = None) -> dict:
    """``{"programs": k, "bytes": b}`` of the saved programs (zeros when there are none)."""
    folder = folder if folder is not None else program_folder()
    k = b = 0
    if folder and os.path.isdir(folder):
        for name in os.listdir(folder):
            if name.endswith(_SUFFIX):
                try:
                    b += os.path.getsize(os.path.join(folder, name))
                    k += 1
                except OSError:
                    continue
    return {"programs": k, "bytes": b}


@functools.lru_cache(maxsize=1)
def _environment() -> tuple:
    """The part of every key that describes the installation and the JAX settings."""
    versions = []
    for name in _LIBRARIES:
        try:
            versions.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            versions.append((name, None))
    from .._version import __version__

    dev = jax.devices()[0]
    return (_FORMAT, __version__, sys.version, tuple(versions), _SOURCE, jax.default_backend(), dev.device_kind)


def _source_hash() -> Optional[str]:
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
_SOURCE = _source_hash()


def _flag(name: str):
    """A JAX setting, read as an attribute (``jax.config.values`` builds a dict on every read)."""
    return getattr(jax.config, name)


def _settings() -> tuple:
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


def _code(code: types.CodeType) -> str:
    return hashlib.sha256(repr(_code_desc(code)).encode()).hexdigest()


_SCALARS = (type(None), bool, int, str, bytes, complex)


def _canon(v, depth: int = 0, seen: Optional[set] = None) -> Any:  # noqa: C901 - one case per kind of value
    """A hashable, process-independent description of ``v`` (raises `_Unkeyable`)."""
    if depth > _MAX_DEPTH:
        raise _Unkeyable("too deep")
    seen = set() if seen is None else seen
    if isinstance(v, (np.ndarray, np.generic, jax.Array)):  # before float: np.float64 is a float
        try:
            a = np.asarray(v)
        except TypeError as exc:  # e.g. PRNG key arrays
            raise _Unkeyable(f"array {type(v).__name__}") from exc
        if a.dtype == object:
            raise _Unkeyable("object array")
        weak = bool(getattr(v, "weak_type", False))
        digest = hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
        return ("a", type(v).__name__, a.dtype.str, a.dtype.name, a.shape, weak, digest)
    if type(v) is float:
        return ("f", v.hex())
    if type(v) in _SCALARS:
        return (type(v).__name__, v)
    if isinstance(v, (float, *_SCALARS)):  # a subclass (an IntEnum, a named float): its class and value
        return ("sub", _canon(type(v), depth + 1, seen), repr(v))
    if isinstance(v, np.dtype):
        return ("dtype", v.str, v.name)
    if isinstance(v, slice):
        return ("slice", _canon((v.start, v.stop, v.step), depth + 1, seen))
    if isinstance(v, range):
        return ("range", v.start, v.stop, v.step)
    if id(v) in seen:
        raise _Unkeyable("cycle")
    seen = seen | {id(v)}
    d = depth + 1
    if type(v) in (tuple, list):
        return (type(v).__name__, tuple(_canon(x, d, seen) for x in v))
    if isinstance(v, tuple) and hasattr(v, "_fields"):  # a named tuple: its class and fields
        return ("namedtuple", _canon(type(v), d, seen), tuple(_canon(x, d, seen) for x in v))
    if isinstance(v, (tuple, list)):
        raise _Unkeyable(f"sequence {type(v).__qualname__}")
    if isinstance(v, dict):  # in insertion order: a trace may iterate over it
        if type(v) is not dict:
            raise _Unkeyable(f"mapping {type(v).__qualname__}")
        return ("dict", tuple((_canon(k, d, seen), _canon(x, d, seen)) for k, x in v.items()))
    if isinstance(v, (set, frozenset)):  # iteration order of strings differs between processes
        raise _Unkeyable("a set")
    if isinstance(v, type):
        if _root(v) not in _KEYABLE_ROOTS:
            raise _Unkeyable(f"class {v!r}")
        return ("type", v.__module__, v.__qualname__)
    if isinstance(v, types.FunctionType):
        return _canon_function(v, d, seen)
    if isinstance(v, types.MethodType):
        return ("method", _canon(v.__func__, d, seen), _canon(v.__self__, d, seen))
    if isinstance(v, functools.partial):
        return ("partial", _canon(v.func, d, seen), _canon(v.args, d, seen), _canon(v.keywords, d, seen))
    if isinstance(v, (types.BuiltinFunctionType, np.ufunc)):
        if _root(v) not in _KEYABLE_ROOTS and not isinstance(v, np.ufunc):
            raise _Unkeyable(f"builtin {v!r}")
        return ("builtin", getattr(v, "__module__", None), getattr(v, "__qualname__", v.__name__))
    if isinstance(v, types.ModuleType):
        if _root(v) not in _KEYABLE_ROOTS and v.__name__.split(".", 1)[0] not in _KEYABLE_ROOTS:
            raise _Unkeyable(f"module {v.__name__}")
        return ("module", v.__name__)
    wrapped = getattr(v, "__wrapped__", None)
    if wrapped is not None and _root(type(v)) in _KEYABLE_ROOTS:  # jax.jit, jax.custom_jvp and friends
        try:  # a custom_jvp's rule and the like live beside __wrapped__
            # custom_jvp's fun, jvp and nondiff_argnums; not __wrapped__, __doc__ or jit's private _jit_info
            rest = {k: x for k, x in vars(v).items() if not k.startswith("_")}
        except TypeError:  # a C object (jax.jit's PjitFunction): its options do not change the traced program
            rest = {}
        return ("wrapped", type(v).__module__, type(v).__qualname__, _canon(wrapped, d, seen), _canon(rest, d, seen))
    return _canon_object(v, d, seen)


def _canon_function(f: types.FunctionType, d: int, seen: set) -> tuple:
    if _root(f) not in _KEYABLE_ROOTS:
        raise _Unkeyable(f"function {f.__module__}.{f.__qualname__} is not part of pbctune or its pinned libraries")
    cells = []
    for c in f.__closure__ or ():
        try:
            contents = c.cell_contents
        except ValueError:  # an empty cell
            cells.append(("empty",))
            continue
        cells.append(_canon(contents, d, seen))
    glob = []
    g = f.__globals__
    for name in f.__code__.co_names:  # plain-data globals; code, classes and modules are covered by the versions
        if name not in g:
            continue
        x = g[name]
        if isinstance(x, (float, *_SCALARS, np.ndarray, np.generic)) or (
            isinstance(x, tuple) and all(isinstance(y, (float, *_SCALARS)) for y in x)
        ):
            glob.append((name, _canon(x, d, seen)))
    return (
        "fn",
        f.__module__,
        f.__qualname__,
        _code(f.__code__),
        tuple(cells),
        _canon(f.__defaults__, d, seen),
        _canon(f.__kwdefaults__, d, seen),
        tuple(glob),
    )


def _canon_object(v, d: int, seen: set) -> tuple:
    cls = type(v)
    if _root(cls) not in _KEYABLE_ROOTS:
        raise _Unkeyable(f"object of class {cls.__module__}.{cls.__qualname__}")
    state = []
    if hasattr(v, "__dict__"):
        state.append(("dict", _canon(dict(vars(v)), d, seen)))
    slots = [s for c in cls.__mro__ for s in getattr(c, "__slots__", ()) if s not in ("__dict__", "__weakref__")]
    for s in slots:
        state.append((s, _canon(getattr(v, s, None), d, seen)))
    python_slots = any("__slots__" in vars(c) for c in cls.__mro__ if c is not object)
    if not hasattr(v, "__dict__") and not python_slots:
        # instances of a Python class have a __dict__ or declared slots: this is a C type (slice,
        # itemgetter, method-wrapper, iterators, ...), whose state the key cannot see
        raise _Unkeyable(f"object of class {cls.__qualname__} has state the key cannot see")
    return ("obj", cls.__module__, cls.__qualname__, tuple(state))


def _canon_treedef(t) -> tuple:
    data = t.node_data()
    if data is None:
        return ("*",)
    typ, aux = data
    return (_canon(typ), _canon(aux), tuple(_canon_treedef(c) for c in t.children()))


def _aval(x) -> tuple:
    return (tuple(np.shape(x)), np.dtype(x.dtype).str, bool(getattr(x, "weak_type", False)))


def _tracing() -> bool:
    """True inside a JAX trace (jit, vmap, grad, make_jaxpr), even where the values at hand are constants.

    A saved program called there would appear in the caller's program as a ``call_exported``
    primitive, which the rigorous interpreter (and jax.export itself, nested) cannot look into.
    """
    return not _trace_state_clean()


_ARRAYS = (np.ndarray, np.generic, jax.Array)  # what equinox.filter_jit traces (equinox.is_array); Tracers too


class _Program:
    """One saved or traced program: the call that takes the array leaves."""

    __slots__ = ("call",)

    def __init__(self, call: Callable):
        self.call = call


_NOT_EXPORTABLE = object()


class _CachedJit:
    """`equinox.filter_jit` with the traced program saved across processes (see the module docstring)."""

    def __init__(self, fun: Callable, checks_as_nan: bool):
        self.fun = fun
        self.checks_as_nan = checks_as_nan
        self.name = getattr(fun, "__qualname__", None) or repr(fun)
        self.jitted = eqx.filter_jit(fun)
        self.memo: dict = {}
        self.lock = threading.RLock()
        functools.update_wrapper(self, fun)

    def __get__(self, obj, objtype=None):  # pragma: no cover - only module-level functions are decorated
        return self if obj is None else functools.partial(self, obj)

    def __call__(self, *args, **kwargs):
        folder = program_folder()
        if folder is None or _flag("jax_disable_jit") or _tracing():
            return self.jitted(*args, **kwargs)
        leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
        dyn, arrays, fast, static = [], [], [], []
        for i, x in enumerate(leaves):  # one pass: this runs on every call (thousands per certificate)
            if isinstance(x, _ARRAYS):
                if isinstance(x, Tracer):
                    return self.jitted(*args, **kwargs)
                dyn.append(i)
                arrays.append(x)
                fast.append((x.shape, x.dtype, getattr(x, "weak_type", False)))
            else:
                static.append((i, type(x), x))
        static = tuple(static)
        try:
            mkey = (treedef, static, tuple(fast), folder, _settings())
            prog = self.memo.get(mkey)
        except TypeError:  # an unhashable static value: filter_jit says why
            return self.jitted(*args, **kwargs)
        if prog is None:
            with self.lock:
                prog = self.memo.get(mkey)
                if prog is None:
                    avals = tuple(_aval(x) for x in arrays)
                    prog = self._load_or_export(folder, treedef, leaves, dyn, static, avals)
                    self.memo[mkey] = prog
        if not isinstance(prog, _Program):  # _NOT_EXPORTABLE
            return self.jitted(*args, **kwargs)
        return prog.call(*arrays)

    def _key(self, treedef, static, avals) -> Optional[str]:
        try:
            desc = (
                _environment(),
                _settings(),
                _canon(self.fun),
                _canon_treedef(treedef),
                tuple((i, _canon(x)) for i, _, x in static),
                avals,
                self.checks_as_nan,
            )
        except _Unkeyable as exc:
            STATS[f"{self.name} unkeyable: {exc}"] += 1
            return None
        return hashlib.sha256(repr(desc).encode()).hexdigest()

    def _load_or_export(self, folder, treedef, leaves, dyn, static, avals):
        key = self._key(treedef, static, avals)
        if key is None:
            return _NOT_EXPORTABLE
        path = os.path.join(folder, key + _SUFFIX)
        marker = os.path.join(folder, key + _UNSAVABLE)
        if os.path.exists(marker):  # a program jax.export could not save: do not try again in every process
            return _NOT_EXPORTABLE
        exp = _read(path)
        if exp is not None:
            _prepare_linalg()
            STATS[f"{self.name} loaded"] += 1
        else:
            exp = self._export(treedef, leaves, dyn)
            if exp is None:
                _write(folder, marker, None)
                return _NOT_EXPORTABLE
            _write(folder, path, exp)
            STATS[f"{self.name} exported"] += 1
        return _Program(jax.jit(exp.call))

    def _export(self, treedef, leaves, dyn):
        fun = self.fun
        template = list(leaves)

        def flat(*arrays):
            full = list(template)
            for i, a in zip(dyn, arrays):
                full[i] = a
            a, k = jax.tree_util.tree_unflatten(treedef, full)
            return fun(*a, **k)

        specs = [
            jax.ShapeDtypeStruct(
                np.shape(leaves[i]), leaves[i].dtype, weak_type=bool(getattr(leaves[i], "weak_type", False))
            )
            for i in dyn
        ]
        try:
            with _equinox_checks("nan" if self.checks_as_nan else None):
                exp = jax.export.export(jax.jit(flat))(*specs)
            exp.serialize()  # outputs that cannot be saved fail here, not at the write
            if any(getattr(a, "weak_type", False) for a in exp.out_avals):
                raise ValueError("weakly typed outputs (a loaded program returns them strongly typed)")
        except PbcError:
            raise
        except Exception as exc:  # noqa: BLE001 - anything jax.export cannot save runs through filter_jit instead
            STATS[f"{self.name} not exportable: {type(exc).__name__}: {str(exc)[:200]}"] += 1
            return None
        return exp


@functools.lru_cache(maxsize=1)
def _prepare_linalg() -> None:
    """Initialize the CPU's LAPACK kernels before a loaded program calls them.

    jaxlib initializes them lazily, when a linear-algebra primitive is *lowered*; a program loaded
    with `jax.export.deserialize` lowers none, and its first LAPACK call then crashed the process
    (a segmentation fault, seen with jax 0.9.2 for cholesky, eigh, lu, solve and inv). Lowering one
    small Cholesky factorization initializes all of them.
    """
    jax.jit(jax.numpy.linalg.cholesky).lower(np.eye(2))


def _read(path: str):
    try:
        with open(path, "rb") as fh:
            blob = fh.read()
    except OSError:
        return None
    try:
        return jax.export.deserialize(bytearray(blob))
    except Exception:  # noqa: BLE001 - a damaged or foreign file: remove it and trace again
        try:
            os.remove(path)
        except OSError:
            pass
        return None


def _write(folder: str, path: str, exp) -> None:
    """Write atomically (a temporary file in the same folder, then a rename); a failure only costs the warm start."""
    if _source_hash() != _SOURCE:  # pbctune's files changed since this process imported them
        return
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(b"" if exp is None else exp.serialize())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.remove(tmp)
            except OSError:
                pass
            raise
    except OSError:
        return


@contextlib.contextmanager
def _equinox_checks(mode: Optional[str]):
    """Trace equinox's runtime checks (`equinox.error_if`) as NaN outputs instead of host callbacks.

    The mode is passed to equinox's jitted check as its explicit ``on_error`` argument, which is part
    of that jit's cache key. Setting equinox's global ``EQX_ON_ERROR`` instead leaked: the check traced
    under it was reused by later traces in the process, which then returned NaN instead of raising.
    """
    if mode is None:
        yield
        return
    from equinox import _errors as eqx_errors

    with _CHECKS_LOCK:
        before = getattr(eqx_errors, "branched_error_if_impl_jit")

        def explicit(x, pred, index, msgs, *, on_error):
            return before(x, pred, index, msgs, on_error=mode if on_error == "default" else on_error)

        setattr(eqx_errors, "branched_error_if_impl_jit", explicit)  # looked up by error_if on every call
        try:
            yield
        finally:
            setattr(eqx_errors, "branched_error_if_impl_jit", before)


_CHECKS_LOCK = threading.Lock()


def cached_jit(fun: Optional[Callable] = None, *, checks_as_nan: bool = False) -> Any:
    """`equinox.filter_jit` whose traced program is saved and reused across processes.

    Calls made inside another trace, calls with values the key cannot describe, and programs that
    `jax.export` cannot save run through `equinox.filter_jit` unchanged.

    Parameters
    ----------
    fun : callable
        The function (also usable as ``@cached_jit(checks_as_nan=True)``).
    checks_as_nan : bool
        Trace the runtime checks of equinox-based libraries (`equinox.error_if`, e.g. diffrax's
        checks of ``saveat.ts`` and ``dt0``) as NaN outputs, since host callbacks cannot be saved.
        Only for functions whose inputs pbctune has already validated against those checks.
    """
    if fun is None:
        return functools.partial(cached_jit, checks_as_nan=checks_as_nan)
    return _CachedJit(fun, checks_as_nan)


def _apply(f, *args):
    return f(*args)


_host = _CachedJit(_apply, False)
_HOST = threading.local()


def on_host(*xs) -> bool:
    """True outside every trace, with ``xs`` concrete and no `host_call` running: a method may use `host_call`."""
    if getattr(_HOST, "depth", 0) or _tracing():
        return False
    return not any(isinstance(x, Tracer) for x in jax.tree_util.tree_leaves(xs))


def host_call(f: Callable, *args):
    """``f(*args)`` on concrete inputs as one compiled (and saved) program instead of op-by-op dispatch.

    Evaluating a model eagerly (``M(q*)``, the Hessian of ``U`` at ``q*``, ...) dispatches every
    primitive as its own small compiled program: about a hundred of them for building and
    certifying one PERA loop, each looked up in the compilation cache in every new process.
    While it runs, `on_host` is False, so a method that calls `host_call` evaluates directly inside.
    """
    _HOST.depth = getattr(_HOST, "depth", 0) + 1
    try:
        return _host(f, *args)
    finally:
        _HOST.depth -= 1
