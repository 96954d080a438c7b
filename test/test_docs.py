"""Every public name is documented (python-control style): a docstring, and numpydoc sections for callables."""

from __future__ import annotations

import inspect

import pytest

import pbctune
import pbctune.models


def _public():
    for mod in (pbctune, pbctune.models):
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.ismodule(obj) or not (inspect.isclass(obj) or callable(obj)):
                continue
            yield f"{mod.__name__}.{name}", obj


@pytest.mark.parametrize("qualname, obj", list(_public()), ids=lambda v: v if isinstance(v, str) else "")
def test_public_name_documented(qualname, obj):
    doc = inspect.getdoc(obj)
    assert doc and len(doc) > 20, f"{qualname} has no docstring"
    if inspect.isfunction(obj):
        params = [
            p for p in inspect.signature(obj).parameters.values() if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
        ]
        if params:
            assert "Parameters" in doc, f"{qualname}: numpydoc 'Parameters' section missing"
        assert "Returns" in doc or "Yields" in doc or "Raises" in doc, f"{qualname}: 'Returns' section missing"


def test_all_names_exist():
    for mod in (pbctune, pbctune.models):
        for name in mod.__all__:
            assert hasattr(mod, name), f"{mod.__name__}.__all__ lists missing {name}"
