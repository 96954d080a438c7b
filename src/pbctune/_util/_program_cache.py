"""Traced programs kept across processes with `jax.export`, so that a second run skips tracing.

JAX's persistent compilation cache (`pbctune._config`) saves XLA's compilation, but every new
process still *traces* each program in Python before it can look the compilation up, and tracing
is most of a warm run (a warm ``pbctune certify --model pera`` spent about 85 % of its time there).
`cached_jit` replaces `equinox.filter_jit` where a program is called from outside any trace: the
first process exports the traced program (StableHLO) to ``<cache folder>/exports`` and saves its
compiled executable beside it; later processes load the executable and call it, so they neither
trace nor lower nor look the compilation up. Where no executable is saved for this machine's CPU,
the exported program is lowered and its compilation comes from the persistent cache.

Soundness of the key
--------------------
A saved program is reused only under a key that determines the traced program completely. The key
is the SHA-256 of a canonical description of everything tracing can see:

* pbctune's version, the Python version, the versions of jax, jaxlib, equinox, diffrax, optimistix,
  lineax and numpy, a hash of every source file of the installed pbctune, the backend and device
  kind, and the JAX settings jax.jit itself keys on (its trace context) with equinox's error mode;
* the function (its module, qualified name and compiled code);
* the argument tree: every node's type and auxiliary data, every array's shape, dtype and weak
  type, and every static (non-array) value by content, recursively: functions by module,
  qualified name, compiled code, closure cells, defaults and the plain-data module globals they
  name; `functools.partial` objects by function and arguments; other objects by type and
  attributes; numpy arrays by their bytes.

The description is `pbctune._util._program_key.describe`. A value that cannot be described this way (a function or class from outside pbctune and the
libraries above, such as a user's own model file; an object with hidden state; a cycle) makes the
call *unkeyable*, and it runs through `equinox.filter_jit` as before. Code outside pbctune is not
keyable because a user's function may call other user code the key cannot see. A saved file that
cannot be read is deleted and the program traced again. Programs that jax.export cannot save
(host callbacks, outputs that are not arrays) also run through `equinox.filter_jit`.

Executables hold machine code, so their file name adds a fingerprint of the CPU (its model and
feature flags) to the key: a cache folder shared by several machines never hands one machine code
compiled for another. They are read with `jax.experimental.serialize_executable`, which unpickles
them; the folder is the user's own, as for JAX's compilation cache.

The cache is off with the compilation cache (``PBCTUNE_CACHE_DIR=off``), and
``PBCTUNE_PROGRAM_CACHE=off`` turns off this layer alone.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform
import tempfile
import threading
from collections import Counter
from typing import Any, Callable, Optional

import equinox as eqx
import jax
import numpy as np
from jax._src.core import trace_state_clean as _trace_state_clean  # no public name; jax is pinned < 0.10
from jax.core import Tracer

from .._config import OFF_VALUES, cache_dir
from .._errors import PbcError
from ._checks import is_concrete
from ._program_key import SOURCE, Unkeyable, aval, describe, describe_treedef, environment, settings, source_hash

__all__ = [
    "cached_jit",
    "host_call",
    "host_evaluated",
    "on_host",
    "program_folder",
    "program_stats",
    "programs_enabled",
    "PROGRAM_ENV",
]

#: Environment variable that turns the saved-program layer off (``off``) while the compilation cache stays on.
PROGRAM_ENV = "PBCTUNE_PROGRAM_CACHE"
_SUFFIX = ".jaxexport"
_EXECUTABLE = ".xlaexe"
_UNSAVABLE = ".unsavable"
#: What each call found, per function: ``loaded``, ``exported``, ``unkeyable: why``, ``not exportable: why`` (for
#: tests and benchmarks).
STATS: Counter = Counter()


def programs_enabled() -> bool:
    """False when `PROGRAM_ENV` turns the saved-program layer off."""
    return os.environ.get(PROGRAM_ENV, "").strip().lower() not in OFF_VALUES


def program_folder() -> Optional[str]:
    """The folder of saved programs, or None when the layer is off."""
    if not programs_enabled() or SOURCE is None:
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


def _flag(name: str):
    """A JAX setting, read as an attribute (``jax.config.values`` builds a dict on every read)."""
    return getattr(jax.config, name)


def _tracing() -> bool:
    """True inside a JAX trace (jit, vmap, grad, make_jaxpr), even where the values at hand are constants.

    A saved program called there would appear in the caller's program as a ``call_exported``
    primitive, which the rigorous interpreter (and jax.export itself, nested) cannot look into.
    """
    return not _trace_state_clean()


_ARRAYS = (np.ndarray, np.generic, jax.Array)  # what equinox.filter_jit traces (equinox.is_array); Tracers too


#: Memo value of a call the layer does not serve (unkeyable or unsavable): it runs through filter_jit.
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
            mkey = (treedef, static, tuple(fast), folder, settings())
            prog = self.memo.get(mkey)
        except TypeError:  # an unhashable static value: filter_jit says why
            return self.jitted(*args, **kwargs)
        if prog is None:
            with self.lock:
                prog = self.memo.get(mkey)
                if prog is None:
                    avals = tuple(aval(x) for x in arrays)
                    prog = self._load_or_export(folder, treedef, leaves, dyn, static, avals)
                    self.memo[mkey] = prog
        if not callable(prog):  # _NOT_EXPORTABLE
            return self.jitted(*args, **kwargs)
        return prog(*arrays)

    def _key(self, treedef, static, avals) -> Optional[str]:
        try:
            desc = (
                environment(),
                settings(),
                describe(self.fun),
                describe_treedef(treedef),
                tuple((i, describe(x)) for i, _, x in static),
                avals,
                self.checks_as_nan,
            )
        except Unkeyable as exc:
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
            _write(folder, path, exp.serialize())
            STATS[f"{self.name} exported"] += 1
        return self._executable(folder, key, exp)

    def _executable(self, folder, key, exp):
        """``exp`` as a callable: its saved executable for this CPU, or compiled now and saved."""
        n_out = exp.out_tree.num_leaves
        trees = (jax.tree_util.tree_structure((tuple(range(len(exp.in_avals))), {})), _list_tree(n_out))
        path = os.path.join(folder, f"{key}-{cpu_fingerprint()}{_EXECUTABLE}")
        compiled = _read_executable(path, *trees)
        if compiled is not None:
            STATS[f"{self.name} executable loaded"] += 1
            return _Loaded(self.name, exp, compiled, path)
        specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in exp.in_avals]
        try:
            _COMPILE.hit = False
            # named after the key, so that the persistent cache holds this program under this key alone
            compiled = jax.jit(_leaves_of(exp.call, f"pbctune_{key[:24]}")).lower(*specs).compile()
            if _COMPILE.hit or key in _FROM_CACHE:
                # XLA:CPU re-serializes an executable read from the persistent cache without its code
                # (it then fails with "Function ... not found" when called): save only fresh compilations.
                # A second compilation in this process may come from JAX's in-memory cache: remember the key.
                _FROM_CACHE.add(key)
                raise ValueError("its compilation came from the persistent cache")
            from jax.experimental.serialize_executable import serialize

            payload, in_tree, out_tree = serialize(compiled)
            if (in_tree, out_tree) != trees:
                raise ValueError(f"unexpected trees {in_tree}, {out_tree}")
        except Exception as exc:  # noqa: BLE001 - not saved: this process and the next lower the exported program
            STATS[f"{self.name} executable not saved: {type(exc).__name__}: {str(exc)[:200]}"] += 1
            return jax.jit(exp.call)
        _write(folder, path, payload)
        return _Loaded(self.name, exp, compiled, None)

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


def _leaves_of(call: Callable, name: str) -> Callable:
    """``call``'s outputs as a flat list, in a function of the given name (the compiled module's name)."""

    def leaves(*arrays):
        return jax.tree_util.tree_leaves(call(*arrays))

    leaves.__name__ = leaves.__qualname__ = name
    return leaves


class _Loaded:
    """A compiled executable of an exported program, called with the program's flat arguments.

    An executable read from a file that fails on its first call (XLA raised ``NOT_FOUND: Function ...
    not found`` for executables re-serialized from the persistent cache) is deleted, and the exported
    program is lowered and compiled instead; the call is repeated, so a genuine error still surfaces.
    """

    def __init__(self, name: str, exp, compiled, path: Optional[str]):
        self.name, self.exp, self.compiled, self.path = name, exp, compiled, path

    def __call__(self, *arrays):
        try:
            out = self.compiled(*arrays)
        except jax.errors.JaxRuntimeError as exc:
            if self.path is None:
                raise
            STATS[f"{self.name} executable failed: {str(exc)[:200]}"] += 1
            try:
                os.remove(self.path)
            except OSError:
                pass
            self.path, fallback = None, jax.jit(self.exp.call)
            self.compiled = lambda *a: jax.tree_util.tree_leaves(fallback(*a))
            out = self.compiled(*arrays)
        self.path = None  # it ran: later errors are the program's own
        return jax.tree_util.tree_unflatten(self.exp.out_tree, out)


#: Per thread: whether the compilation in progress was read from the persistent cache.
_COMPILE = threading.local()
#: Keys whose compilation this process read from the persistent cache.
_FROM_CACHE: set = set()


def _on_event(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _COMPILE.hit = True


jax.monitoring.register_event_listener(_on_event)


def _list_tree(n: int):
    return jax.tree_util.tree_structure(list(range(n)))


@functools.lru_cache(maxsize=1)
def cpu_fingerprint() -> str:
    """A short hash of this machine's CPU: architecture, model name and feature flags.

    Part of a saved executable's file name, since XLA compiles for the host's instruction set.
    """
    parts = [platform.system(), platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo") as fh:
            seen = set()
            for line in fh:
                name, _, value = line.partition(":")
                name = name.strip()
                if name in ("vendor_id", "model name", "flags", "Features", "CPU implementer", "CPU part"):
                    if name not in seen:
                        seen.add(name)
                        parts.append(f"{name}={value.strip()}")
    except OSError:
        pass
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def _read_executable(path: str, in_tree, out_tree):
    def load(blob):
        from jax.experimental.serialize_executable import deserialize_and_load

        _prepare_linalg()
        return deserialize_and_load(blob, in_tree, out_tree)

    return _decode(path, load)


def _read(path: str):
    return _decode(path, lambda blob: jax.export.deserialize(bytearray(blob)))


def _decode(path: str, decode: Callable):
    """``decode(bytes of path)``, or None where there is no such file; a file that does not decode
    (damaged, or written by another version) is removed, and the program is traced or compiled again."""
    try:
        with open(path, "rb") as fh:
            blob = fh.read()
    except OSError:
        return None
    try:
        return decode(blob)
    except Exception:  # noqa: BLE001 - any failure to decode: remove the file and start over
        try:
            os.remove(path)
        except OSError:
            pass
        return None


def _write(folder: str, path: str, blob: Optional[bytes | bytearray]) -> None:
    """Write atomically (a temporary file in the same folder, then a rename); a failure only costs the warm start."""
    if source_hash() != SOURCE:  # pbctune's files changed since this process imported them
        return
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(b"" if blob is None else blob)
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
    The mode holds in this thread only: another thread tracing meanwhile (`pbctune reproduce` traces
    its gain sets concurrently) keeps checks that raise.
    """
    if mode is None:
        yield
        return
    _install_checks_hook()
    before = getattr(_CHECKS, "mode", None)
    _CHECKS.mode = mode
    try:
        yield
    finally:
        _CHECKS.mode = before


#: Per thread: the mode `_equinox_checks` gives equinox's checks that ask for the default one.
_CHECKS = threading.local()


@functools.lru_cache(maxsize=1)
def _install_checks_hook() -> None:
    """Route equinox's jitted check through `_CHECKS` (once; looked up by error_if on every call)."""
    from equinox import _errors as eqx_errors

    original = getattr(eqx_errors, "branched_error_if_impl_jit")

    def explicit(x, pred, index, msgs, *, on_error):
        mode = getattr(_CHECKS, "mode", None)
        return original(x, pred, index, msgs, on_error=mode if mode is not None and on_error == "default" else on_error)

    setattr(eqx_errors, "branched_error_if_impl_jit", explicit)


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
    return not getattr(_HOST, "depth", 0) and not _tracing() and is_concrete(*xs)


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


def host_evaluated(fun: Callable) -> Callable:
    """Decorator: on concrete inputs outside any trace, ``fun(*args)`` runs as one `host_call`.

    Inside a trace (or inside the `host_call` itself) ``fun`` runs as written, so it stays traceable.
    """

    @functools.wraps(fun)
    def wrapper(*args):
        if on_host(*args):
            return host_call(fun, *args)
        return fun(*args)

    return wrapper
