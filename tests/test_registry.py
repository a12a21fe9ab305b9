"""vbc.registry: one table of coordinate methods; names, cage kinds, options, plug-ins."""
import numpy as np
import pytest

from vbc import registry
from vbc.baselines import HarmonicCoordinates, MeanValueCoordinates, mean_value_coordinates
from vbc.errors import VBCError

from .conftest import check_coordinates
from .deform_helpers import MeanValue2D


def test_names_build_the_classical_methods(l_cage, rng):
    assert registry.method_names() == ["harmonic", "lbc", "mvc"]  # vbc needs a model file
    mvc = registry.build_method("MVC", l_cage, h=0.1)  # an option mvc does not take is ignored
    assert isinstance(mvc, MeanValueCoordinates)
    X = rng.random((50, 2)) * 2
    X = X[l_cage.contains(X)]
    np.testing.assert_array_equal(mvc(X), mean_value_coordinates(l_cage, X))
    hc = registry.build_method("harmonic", l_cage, h=0.2)
    assert isinstance(hc, HarmonicCoordinates)  # h reached the mesher: the same mesh as built directly
    assert hc.mesh.n_vertices == HarmonicCoordinates(l_cage, h=0.2).mesh.n_vertices < \
        HarmonicCoordinates(l_cage, h=0.1).mesh.n_vertices


def test_methods_on_one_interior_mesh_share_it(square_cage):
    hc = registry.build_method("harmonic", square_cage, h=0.25)
    lbc = registry.build_method("lbc", square_cage, h=0.05, mesh=hc.mesh)
    assert lbc.mesh is hc.mesh


def test_unknown_names_and_model_only_methods_are_refused(square_cage):
    with pytest.raises(VBCError, match="unknown coordinate method; choose from harmonic, lbc, mvc"):
        registry.build_method("foo", square_cage)
    with pytest.raises(VBCError, match="unknown coordinate method"):
        registry.parse_method_names("mvc,foo")
    with pytest.raises(VBCError, match="trained model file"):
        registry.parse_method_names("vbc")
    assert registry.parse_method_names(["mvc, harmonic", "mvc"]) == ["mvc", "harmonic"]


def test_registered_method_with_its_cage_kinds(monkeypatch, l_cage, cube_cage, rng):
    monkeypatch.setitem(registry.METHODS, "mvc2d", registry.Method("mvc2d", build=MeanValue2D, dims=(2,)))
    assert "mvc2d" in registry.method_names()
    X = rng.random((40, 2)) * 2
    X = X[l_cage.contains(X)]
    W = registry.build_method("mvc2d", l_cage)(X)
    check_coordinates(W, l_cage.V, X, tol=1e-10, nonneg_tol=np.inf)
    np.testing.assert_allclose(W, mean_value_coordinates(l_cage, X), atol=1e-12)  # peer implementation
    with pytest.raises(VBCError, match="supports 2D cages, not this 3D one"):
        registry.build_method("mvc2d", cube_cage)
    with pytest.raises(VBCError, match="needs a build or a load"):
        registry.register(registry.Method("nothing"))


def test_a_model_for_another_cage_is_refused(square_cage, l_cage):
    class Fake:
        cage = l_cage

    registry.check_same_cage(Fake(), l_cage, "m.vbc")
    with pytest.raises(VBCError, match="m.vbc: the model was trained on another cage"):
        registry.check_same_cage(Fake(), square_cage, "m.vbc")
