"""User model factories: ``path/to/file.py:factory`` or ``package.module:factory`` -> the function.

Shared by the command line (``--model file.py:factory``) and the sweep's workers, which rebuild a
user's model from the same text.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys

from .._errors import ModelError

__all__ = ["load_factory", "safe_name"]


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "model"


def load_factory(text: str):
    """``path/to/file.py:factory`` or ``package.module:factory`` -> the callable ``factory``.

    Raises
    ------
    ModelError
        No ``:``, a file that does not exist or does not import, a module that
        cannot be imported, no attribute of that name, or one that is not callable.
    """
    where, sep, attr = str(text).rpartition(":")
    if not sep or not where or not attr.isidentifier():
        raise ModelError(
            f"--model {text!r}: expected a built-in name, robot:NAME, path/to/file.py:factory or "
            "package.module:factory (factory a Python function name)."
        )
    if where.endswith(".py") or os.sep in where or "/" in where:
        path = os.path.abspath(where)
        if not os.path.isfile(path):
            raise ModelError(f"--model {text!r}: the file {where!r} does not exist; give the path of a .py file.")
        modname = "pbctune_user_model_" + safe_name(os.path.splitext(os.path.basename(path))[0])
        spec = importlib.util.spec_from_file_location(modname, path)
        if spec is None or spec.loader is None:
            raise ModelError(f"--model {text!r}: {where!r} cannot be loaded as a Python module; give a .py file.")
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module
        try:
            spec.loader.exec_module(module)
        except Exception as exc:  # noqa: BLE001 - user code may raise anything; reported with its type
            sys.modules.pop(modname, None)
            raise ModelError(
                f"--model {text!r}: running {where!r} failed ({type(exc).__name__}: {exc}); fix the file."
            ) from exc
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as exc:
            raise ModelError(
                f"--model {text!r}: cannot import module {where!r} ({exc}); install it, add its folder to "
                "PYTHONPATH, or give the path of the file: path/to/file.py:factory."
            ) from exc
        except Exception as exc:  # noqa: BLE001 - user code may raise anything
            raise ModelError(
                f"--model {text!r}: importing {where!r} failed ({type(exc).__name__}: {exc}); fix the module."
            ) from exc
    fn = getattr(module, attr, None)
    if fn is None:
        public = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_"))
        raise ModelError(f"--model {text!r}: {where!r} defines no {attr!r}; its public callables are {public}.")
    if not callable(fn):
        raise ModelError(f"--model {text!r}: {attr!r} in {where!r} is a {type(fn).__name__}, not a function.")
    return fn
