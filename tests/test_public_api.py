"""The top-level names (warpskin/__init__.py): each resolves to its module's object,
the names moved to their modules still work for a release with a DeprecationWarning
that names the new place, and modules are reachable as attributes."""

import importlib
import warnings

import pytest

import warpskin as ws


def test_every_public_name_resolves_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ws.__all__:
            assert getattr(ws, name) is not None, name


@pytest.mark.parametrize("name", sorted(ws._MOVED))
def test_a_moved_name_warns_and_is_the_same_object(name):
    module = importlib.import_module(f"warpskin.{ws._MOVED[name]}")
    with pytest.warns(DeprecationWarning, match=rf"warpskin\.{name} moves to warpskin\.{ws._MOVED[name]}\.{name}"):
        old = getattr(ws, name)
    assert old is getattr(module, name)
    assert name not in ws.__all__


def test_modules_are_attributes_and_unknown_names_are_errors():
    assert ws.io.read_dmat is importlib.import_module("warpskin.io").read_dmat
    assert ws.rotations.quaternion_to_matrix is importlib.import_module("warpskin.rotations").quaternion_to_matrix
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        ws.no_such_name  # noqa: B018
