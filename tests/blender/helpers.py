"""Helpers both Blender test files use.  No bpy at import (conftest imports it inside its fixtures)."""

from __future__ import annotations

import importlib

import pytest

from fake_estimate import sk

W, H = 640, 480
#: Every clickable site (the estimator's one list).
CLICKED = tuple(sk.CLICKABLE_SITES)


def sub(addon, name):
    """The add-on's submodule ``name`` (e.g. ``"blender.rig"``) as installed from the zip."""
    return importlib.import_module(f"{addon.__name__}.{name}")


def operator_error(op, **kw) -> str:
    """The report of an operator call that must fail: a message for the artist, never a traceback."""
    with pytest.raises(RuntimeError) as e:
        op(**kw)
    msg = str(e.value)
    assert "Traceback" not in msg, msg
    return msg
