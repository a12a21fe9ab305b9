"""vbc's glTF files checked by a reader that is not ours: the Khronos glTF-Validator.

``make test`` installs the validator (npm, ``tools/gltf-validator``); without node or its
``node_modules`` this file is skipped. Every file vbc writes must get no error and no warning:
skins with one set of 4 or many sets of influences, capped, clamped, animated and posed, 2D meshes in
the plane, a VBC model's binding, the viewer's download, ``.glb`` and ``.gltf`` (embedded buffer).
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from vbc import registry
from vbc.demo import bundled
from vbc.geometry import read_cage, read_mesh

from .conftest import run_cli, small_config

TOOL = Path(__file__).resolve().parents[1] / "tools" / "gltf-validator"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None or not (TOOL / "node_modules" / "gltf-validator").is_dir(),
                                reason="node or tools/gltf-validator/node_modules missing (make test installs it)")

SPHERE = [bundled(f"3d/sphere_{s}.obj") for s in ("cage", "mesh", "cage_deformed")]
BISHOP = [bundled(f"3d/bishop_{s}.obj") for s in ("cage", "mesh", "cage_deformed")]
GINGER = [bundled("2d/gingerbread_cage.txt"), bundled("2d/gingerbread_mesh.obj")]


def validate(*paths) -> list[dict]:
    r = subprocess.run([NODE, str(TOOL / "validate.mjs"), *map(str, paths)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def assert_clean(reports):
    for rep in reports:
        assert rep["errors"] == 0 and rep["warnings"] == 0, (rep["file"], rep["messages"][:5])


def _export(tmp_path, capsys, name, *args):
    rc, _, err = run_cli(["export", *map(str, args), "-o", tmp_path / name, "--quiet"], capsys)
    assert rc == 0, err
    return tmp_path / name


def test_cli_exports_pass_the_khronos_validator(tmp_path, capsys):
    cage, mesh, key = SPHERE
    bc, bm, bk = BISHOP
    files = [
        _export(tmp_path, capsys, "rest.glb", "--coords", "mvc", "--cage", cage, mesh),
        _export(tmp_path, capsys, "posed.gltf", "--coords", "mvc", "--cage", cage, mesh, "--keys", key),
        _export(tmp_path, capsys, "anim.glb", "--coords", "mvc", "--cage", cage, mesh, "--keys", key, cage,
                "--frames", "7", "--interp", "catmull-rom", "--loop", "--max-influences", "4"),
        # concave: MVC's negative weights clamped; LBC's round-off negatives zeroed; harmonic
        _export(tmp_path, capsys, "clamped.glb", "--coords", "mvc", "--cage", bc, bm, "--keys", bk,
                "--negative", "clamp", "--max-influences", "8"),
        _export(tmp_path, capsys, "lbc.gltf", "--coords", "lbc", "--cage", bc, bm, "--keys", bk, "--from-rest",
                "--frames", "4"),
        _export(tmp_path, capsys, "plane.glb", "--coords", "harmonic", "--cage", GINGER[0], GINGER[1]),
    ]
    assert_clean(validate(*files))


def test_a_vbc_model_and_the_viewer_download_pass_the_khronos_validator(tmp_path, capsys):
    from vbc.field.model import VBCModel
    from vbc.simplices import build_virtual_simplices
    from vbc.viz.viewer import build_scene

    cage_f, mesh_f, key = SPHERE
    cage, mesh = read_cage(cage_f), read_mesh(mesh_f)
    vs = build_virtual_simplices(cage, mesh.V, seed=0)
    model_path = tmp_path / "m.vbc"
    VBCModel(vs, small_config(), seed=0).save(model_path)
    model_glb = _export(tmp_path, capsys, "vbc.glb", model_path, mesh_f, "--keys", key)
    scene = build_scene([registry.load_method(model_path), registry.build_method("mvc", cage)], mesh)
    P = cage.V + 0.05 * np.sin(5 * cage.V)
    paths = [model_glb]
    for i, (name, cap) in enumerate([(n, c) for n in scene.weights for c in (4, None)]):
        glb, _ = scene.export_glb(name, cap, P.tolist())
        paths.append(tmp_path / f"view{i}.glb")
        paths[-1].write_bytes(glb)
    assert_clean(validate(*paths))
