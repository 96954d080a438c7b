"""Package-wide JAX configuration: float64, and the persistent compilation cache (warm starts).

* float64 throughout (``jax_enable_x64``).
* The JAX persistent compilation cache is **on by default**, in the
  platform's user cache directory (``platformdirs.user_cache_dir("pbctune")``
  + ``/jax``: ``~/.cache/pbctune/jax`` on Linux,
  ``~/Library/Caches/pbctune/jax`` on macOS, ``%LOCALAPPDATA%\\pbctune\\Cache\\jax``
  on Windows). A second process reuses the compiled certificate, tuning and
  simulation programs instead of compiling them again.
* ``PBCTUNE_CACHE_DIR=/some/folder`` moves it; ``PBCTUNE_CACHE_DIR=off``
  (or ``0``, ``false``, ``no``, ``none``) disables it. Unset or empty: the
  default folder. A folder configured with JAX's own
  ``jax_compilation_cache_dir`` (before importing pbctune) is left as it is.
* ``pbctune cache info`` and ``pbctune cache clear`` show and empty it.

Why XLA's C++ log is silenced while the cache is on
---------------------------------------------------
On every x86 CPU with AVX-512, XLA:CPU compiles with the LLVM *tuning*
flags ``+prefer-no-gather,+prefer-no-scatter``. When it reloads a cached
program it compares the compile-time feature list with the host's ISA
features (``llvm::sys::getHostCPUFeatures``), which never contain tuning
flags, and logs ``E ... cpu_aot_loader.cc ... Target machine feature
+prefer-no-gather is not supported on the host machine ... could lead to
execution errors such as SIGILL`` for every program loaded, plus
``W ... pjrt_executable.cc ... Assume version compatibility``. The second
line is logged on every host (with or without AVX-512) for every program
loaded from the cache. Both are false alarms on the machine that wrote the
cache (XLA's own loader test adds the two flags to the host features before
comparing). The lines come from XLA's C++ logger, which Python cannot filter
line by line, so while the cache is on pbctune sets
XLA's C++ log level to 3 (``TF_CPP_MIN_LOG_LEVEL=3``: fatal errors only;
Python exceptions and warnings are unaffected) unless the user has set
``TF_CPP_MIN_LOG_LEVEL`` themselves; set it (e.g. to 0) to see XLA's log.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Optional

__all__ = ["CACHE_ENV", "OFF_VALUES", "cache_dir", "cache_setting", "enable_cache"]

#: The environment variable that moves (a folder) or disables (``off``) the compilation cache.
CACHE_ENV = "PBCTUNE_CACHE_DIR"
#: Values of `CACHE_ENV` that disable the cache (case-insensitive).
OFF_VALUES = ("off", "0", "false", "no", "none")
#: Compilations shorter than this (seconds) are not written to the cache. JAX's default is 1 s; pbctune
#: compiles many programs of well under 1 s, and all of them together take a few hundred KiB: cache them all.
MIN_COMPILE_SECONDS = 0.0


def default_cache_dir() -> str:
    """The platform's user cache directory for pbctune's compiled programs (``.../pbctune/jax``)."""
    import platformdirs

    return os.path.join(platformdirs.user_cache_dir("pbctune", appauthor=False), "jax")


def cache_setting() -> tuple[Optional[str], str]:
    """``(folder or None, where the setting comes from)`` as `CACHE_ENV` and the defaults give it."""
    raw = os.environ.get(CACHE_ENV)
    if raw is not None and raw.strip().lower() in OFF_VALUES:
        return None, f"{CACHE_ENV}={raw}"
    if raw is not None and raw.strip():
        return os.path.abspath(os.path.expanduser(raw.strip())), f"{CACHE_ENV}"
    return default_cache_dir(), "default (platformdirs user cache directory)"


def cache_dir() -> Optional[str]:
    """The folder of the persistent compilation cache in use, or None when it is off."""
    import jax

    return getattr(jax.config, "jax_compilation_cache_dir", None) or None  # `values` builds a dict per read


def enable_cache() -> Optional[str]:
    """Switch the persistent compilation cache on as `cache_setting` says; returns the folder or None.

    Called once when pbctune is imported. A folder that cannot be created is
    reported with a warning (and the run goes on without the cache).
    """
    import jax

    if jax.config.values.get("jax_compilation_cache_dir"):
        return jax.config.values["jax_compilation_cache_dir"]
    folder, _ = cache_setting()
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        warnings.warn(
            f"pbctune: cannot create the compilation cache folder {folder!r} ({exc}); running without the "
            f"cache. Set {CACHE_ENV} to a writable folder, or {CACHE_ENV}=off.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return folder


def _quiet_xla_cpp_log() -> None:
    """XLA's C++ log at fatal errors only (the reason is in the module docstring).

    The environment variable covers a jax imported after pbctune (and child
    processes); absl's runtime setter covers a jax that was imported first.
    """
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"
    try:
        from jax._src.lib import utils as _xla_utils  # pyright: ignore[reportPrivateImportUsage]  # jaxlib's absl setter has no public name

        _xla_utils.absl_set_min_log_level(3)
    except (ImportError, AttributeError):  # another jaxlib: the environment variable alone
        pass


#: The user's own TF_CPP_MIN_LOG_LEVEL, if any ("1" with jax already imported is jax's own default, not a choice).
_USER_LEVEL = os.environ.get("TF_CPP_MIN_LOG_LEVEL")
if "jax" in sys.modules and _USER_LEVEL == "1":
    _USER_LEVEL = None
_QUIET = cache_setting()[0] is not None and _USER_LEVEL is None
if _QUIET:
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "3"  # before jax (and jaxlib's C++ logger) is imported

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
if enable_cache() is not None and _QUIET:
    _quiet_xla_cpp_log()
