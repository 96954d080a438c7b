"""Command line: ``pbctune cache {info, clear}``, the persistent compilation cache (warm starts).

The cache is configured when pbctune is imported (`pbctune._config`): on by
default in the platform's user cache directory, moved with
``PBCTUNE_CACHE_DIR=/folder``, disabled with ``PBCTUNE_CACHE_DIR=off``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil

from .._config import CACHE_ENV, cache_dir, cache_setting
from .._errors import PbcError
from .._util._program_cache import PROGRAM_ENV, program_stats, programs_enabled

__all__ = ["register", "cmd_cache_info", "cmd_cache_clear", "cache_stats"]


def cache_stats(folder) -> dict:
    """``{"entries": k, "bytes": b}`` of the cached programs in ``folder`` (zeros when it does not exist)."""
    entries = size = 0
    if folder and os.path.isdir(folder):
        for root, _, files in os.walk(folder):
            for f in files:
                try:
                    size += os.path.getsize(os.path.join(root, f))
                except OSError:
                    continue
                entries += f.endswith("-cache")
    return {"entries": entries, "bytes": size}


def _human(b: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if b < 1024 or unit == "GiB":
            return f"{b:.0f} {unit}" if unit == "B" else f"{b:.1f} {unit}"
        b /= 1024
    return f"{b} B"  # pragma: no cover


def cmd_cache_info(args) -> int:
    """``pbctune cache info``: where the compilation cache is, how it was chosen, and its size."""
    folder = cache_dir()
    configured, source = cache_setting()
    info = {
        "enabled": folder is not None,
        "folder": folder,
        "setting": source if folder == configured or folder is None else "jax_compilation_cache_dir (JAX config)",
        "env": {CACHE_ENV: os.environ.get(CACHE_ENV)},
        **cache_stats(folder),
        "saved_programs": program_stats(os.path.join(folder, "exports") if folder else None)["programs"],
        "saved_programs_enabled": programs_enabled(),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    if folder is None:
        print(f"compilation cache: off ({source}); unset {CACHE_ENV} to use the default folder")
        return 0
    print(f"compilation cache: on, {folder}")
    print(f"chosen by:         {info['setting']}")
    saved = info["saved_programs"] if info["saved_programs_enabled"] else f"off ({PROGRAM_ENV}=off)"
    print(
        f"contents:          {info['entries']} compiled programs, {saved} saved traced programs, {_human(info['bytes'])}"
    )
    print(f"move it with {CACHE_ENV}=/folder, disable it with {CACHE_ENV}=off, empty it with `pbctune cache clear`")
    return 0


def cmd_cache_clear(args) -> int:
    """``pbctune cache clear``: delete the cached compiled programs (the next run compiles them again)."""
    folder = cache_dir()
    if folder is None:
        folder, source = cache_setting()
        if folder is None:
            raise PbcError(
                f"the compilation cache is off ({source}), so there is no folder to clear; unset {CACHE_ENV} "
                f"or set it to the folder to clear."
            )
    before = cache_stats(folder)
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            path = os.path.join(folder, name)
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
    out = {"folder": folder, "removed_entries": before["entries"], "removed_bytes": before["bytes"]}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"removed {before['entries']} compiled programs ({_human(before['bytes'])}) from {folder}")
    return 0


def register(subparsers) -> None:
    """Add ``pbctune cache info`` and ``pbctune cache clear`` to ``pbctune``'s parser."""
    c = subparsers.add_parser(
        "cache",
        help="the persistent compilation cache (warm starts): info, clear",
        description="The JAX persistent compilation cache that makes a second run start warm. On by default in "
        f"the platform's user cache directory; {CACHE_ENV}=/folder moves it, {CACHE_ENV}=off disables it.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = c.add_subparsers(dest="cache_command", metavar="ACTION", required=True)
    i = sub.add_parser("info", help="where the cache is and its size", description=cmd_cache_info.__doc__)
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_cache_info)
    k = sub.add_parser("clear", help="delete the cached programs", description=cmd_cache_clear.__doc__)
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(func=cmd_cache_clear)
