"""The Blender add-on's binding code (``blender/vbc_cage_deform/compute.py``), which imports no
``bpy``: its refusals are one line (a BindError the operator reports), checked here without Blender."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "src" / "vbc" / "data"


@pytest.fixture(scope="module")
def compute():
    spec = importlib.util.spec_from_file_location("vbc_addon_compute", ROOT / "blender" / "vbc_cage_deform" /
                                                  "compute.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A 3D model of the sphere cage and a 2D one of the gingerbread, 3 steps each."""
    from vbc.geometry import read_cage, read_mesh
    from vbc.training.fit import fit

    out = tmp_path_factory.mktemp("models")
    cage3 = read_cage(DATA / "3d" / "sphere_cage.obj")
    X = read_mesh(DATA / "3d" / "sphere_mesh.obj").V[::8]
    fit(cage3, X, steps=3, batch=256, seed=0).save(out / "s3.vbc")
    cage2 = read_cage(DATA / "2d" / "gingerbread_cage.txt")
    fit(cage2, None, steps=3, batch=256, seed=0).save(out / "g2.vbc")
    return out, cage3, X


@pytest.mark.parametrize("what, match", [("folder", "is a folder, not a vbc model file"),
                                         ("2D model", "a 2D model; a Blender cage needs a 3D one"),
                                         ("singular frame", "not the model's cage"),
                                         ("no vertices", "the mesh has no vertices to bind")])
def test_bad_bindings_are_one_line_bind_errors(compute, models, what, match):
    """Each was a traceback in Blender (LinAlgError of a frame scaled to 0, a reduction over no
    vertices) or named the wrong thing (a folder as 'no such model file', a 2D model by its
    vertex count)."""
    out, cage, X = models
    args = dict(X=X, cage_V=cage.V, cage_F=cage.F, method="model", model_path=str(out / "s3.vbc"))
    args.update({"folder": dict(model_path=str(out)), "2D model": dict(model_path=str(out / "g2.vbc")),
                 "singular frame": dict(cage_V=cage.V + 5, frames={"world": np.eye(4), "local": np.zeros((4, 4))}),
                 "no vertices": dict(X=np.zeros((0, 3)))}[what])
    with pytest.raises(compute.BindError, match=match):
        compute.compute_in_process(**args)
    indptr, indices, data, info = compute.compute_in_process(X=X, cage_V=cage.V, cage_F=cage.F, method="model",
                                                             model_path=str(out / "s3.vbc"))
    assert info["frame"] == "world" and len(indptr) == len(X) + 1
