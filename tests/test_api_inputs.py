"""The Python API refuses bad arguments with a VBCError naming them (not an error from deep inside
numpy or torch), and never returns a silently wrong result for them."""
import os

import numpy as np
import pytest

import vbc
from vbc.applications import bind
from vbc.errors import VBCError
from vbc.registry import build_method
from vbc.simplices import build_virtual_simplices

SQUARE = [[0, 0], [1, 0], [1, 1], [0, 1]]


@pytest.fixture(scope="module")
def square_model():
    return vbc.fit(vbc.make_cage(SQUARE), steps=2, batch=100, seed=0)


def test_make_cage_loop_keeps_the_callers_vertex_order():
    house = np.array([[0, 0], [1, 0], [1, 1], [0.5, 1.5], [0, 1]], float)
    V = house[[0, 2, 4, 1, 3]]  # the same polygon, vertices listed in another order
    cage = vbc.make_cage(V, F=[0, 3, 1, 4, 2])  # boundary order, as indices into V
    assert np.array_equal(cage.V, V)
    X = np.array([[0.5, 0.5], [0.2, 0.3], [0.5, 1.2]])
    W = build_method("mvc", cage)(X)
    assert np.abs(W @ V - X).max() < 1e-12 and np.allclose(W.sum(1), 1)


@pytest.mark.parametrize("loop, match", [([0, 1, 2, 7], "exactly once"), ([-1, 0, 1, 2], "exactly once"),
                                         ([0.5, 1, 2, 3], "integer vertex indices"), ([0, 1, 1, 2], "exactly once")])
def test_make_cage_bad_loops(loop, match):
    with pytest.raises(VBCError, match=match):
        vbc.make_cage(SQUARE, F=loop)


@pytest.mark.parametrize("V, match", [(np.ones((4, 2), bool), "dtype bool"), (np.ones((4, 2)) * 1j, "complex"),
                                      ([[0, 0], [1, 0], [1]], "rectangular")])
def test_make_cage_bad_vertex_arrays(V, match):
    with pytest.raises(VBCError, match=match):
        vbc.make_cage(V)


def test_make_cage_3d_needs_faces():
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    with pytest.raises(VBCError, match="triangle mesh"):
        vbc.make_cage(V, np.zeros((0, 3), int))
    with pytest.raises(VBCError, match="integer vertex indices"):
        vbc.make_cage(V, np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]) + 0.5)


@pytest.mark.parametrize("batch", [-1, 0, 2.5])
def test_model_call_batch_is_checked(square_model, batch):
    with pytest.raises(VBCError, match="batch"):
        square_model(np.array([[0.5, 0.5]]), batch=batch)


def test_fit_arguments(square_model):
    with pytest.raises(VBCError, match="fit needs a Cage"):
        vbc.fit("square.txt", steps=2)
    with pytest.raises(VBCError, match="unsupported device|unknown device"):
        vbc.fit(vbc.make_cage(SQUARE), steps=2, device="tpu")
    with pytest.raises(VBCError, match="unknown preset"):
        vbc.fit(vbc.make_cage(SQUARE), steps=2, preset=["fast"])
    m = vbc.fit(vbc.make_cage(SQUARE), steps=2, batch=100, seed=np.int64(3))  # a numpy integer seed
    assert m.meta["seed"] == 3


def test_api_inputs_from_torch_and_by_mistake_are_read_or_named(square_model):
    """From helper-31's fuzz: a tensor that requires grad was torch's RuntimeError in make_cage
    (model(X) took it), bfloat16 a TypeError, simplices="junk" an AttributeError, a Mesh for
    the mesh vertices 'dtype object', strict="no" taken as true, a ragged list numpy's error."""
    import torch

    V = torch.tensor(SQUARE, dtype=torch.float64, requires_grad=True)
    assert np.array_equal(vbc.make_cage(V).V, np.asarray(SQUARE, float))
    with pytest.raises(VBCError, match="strict must be True or False, got 'no'"):
        vbc.make_cage(SQUARE, strict="no")
    with pytest.raises(VBCError, match="BFloat16; give float32 or float64"):
        square_model(torch.tensor([[0.5, 0.5]], dtype=torch.bfloat16))
    with pytest.raises(VBCError, match="not a rectangular array of numbers"):
        square_model([[0.5, 0.5], [0.2]])
    with pytest.raises(VBCError, match="simplices must be a VirtualSimplices"):
        vbc.fit(vbc.make_cage(SQUARE), steps=2, simplices="junk")
    mesh = vbc.geometry.io.Mesh(V=np.array([[0.5, 0.5], [0.6, 0.5], [0.5, 0.6]]), F=np.array([[0, 1, 2]]))
    with pytest.raises(VBCError, match=r"a Mesh: pass mesh.V"):
        vbc.fit(vbc.make_cage(SQUARE), mesh, steps=2)


def test_arap_refuses_a_deformed_cage_of_no_extent(square_model):
    from vbc.training.arap import finetune_arap

    X = np.array([[0.5, 0.5], [0.6, 0.5], [0.5, 0.6]])
    with pytest.raises(VBCError, match="the deformed cage has no extent"):
        finetune_arap(square_model, X, np.array([[0, 1, 2]]), np.full((4, 2), 0.3), steps=2)


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="a CUDA GPU is present")
def test_cuda_without_a_gpu_is_a_vbc_error(tmp_path, square_model):
    with pytest.raises(VBCError, match="no CUDA GPU"):
        vbc.fit(vbc.make_cage(SQUARE), steps=2, device="cuda")
    square_model.save(tmp_path / "m.vbc")
    with pytest.raises(VBCError, match="no CUDA GPU"):
        vbc.load_model(tmp_path / "m.vbc", device="cuda")


def test_simplex_build_checks_its_mesh_vertices():
    cage = vbc.make_cage(SQUARE)
    with pytest.raises(VBCError, match="outside the cage"):
        build_virtual_simplices(cage, np.array([[0.5, 0.5], [3.0, 3.0]]))
    with pytest.raises(VBCError, match="NaN"):
        build_virtual_simplices(cage, np.array([[0.5, np.nan]]))
    with pytest.raises(VBCError, match="seed"):
        build_virtual_simplices(cage, seed=-1)
    with pytest.raises(VBCError, match="max_per_vertex"):
        build_virtual_simplices(cage, max_per_vertex=2.7)
    vs = build_virtual_simplices(cage, np.array([[0.5, 0.5, 0.0]]))  # (n, 3) with z = 0, as points
    assert len(vs.simplices)


def test_bind_arguments(square_model):
    X = np.array([[0.5, 0.5], [0.25, 0.75]])
    with pytest.raises(VBCError, match="bind needs a coordinate method"):
        bind("model.vbc", X)
    for bad in (0.5, -1.0, float("nan")):
        with pytest.raises(VBCError, match="prune_tol"):
            bind(square_model, X, prune_tol=bad)
    with pytest.raises(VBCError, match="batch_size"):
        bind(square_model, X, batch_size=0)
    with pytest.raises(VBCError, match="build_method needs a Cage"):
        build_method("mvc", np.array(SQUARE, float))


@pytest.mark.parametrize("path", [b"cage.txt", None, 3])
def test_paths_that_are_not_paths(path):
    with pytest.raises(VBCError, match="expected a file path"):
        vbc.read_cage(path)
    with pytest.raises(VBCError, match="expected a file path"):
        vbc.load_model(path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_atomic_writes_refuse_special_files_and_follow_links(tmp_path, square_model):
    fifo = tmp_path / "fifo.vbc"
    os.mkfifo(fifo)
    with pytest.raises(VBCError, match="not a regular file"):
        square_model.save(fifo)
    assert fifo.is_fifo()
    real, link = tmp_path / "real.vbc", tmp_path / "link.vbc"
    real.write_text("old")
    link.symlink_to(real.name)
    square_model.save(link)
    assert link.is_symlink() and real.stat().st_size > 100
    assert vbc.load_model(link).K == 4


def _binding():
    cage = vbc.make_cage(SQUARE)
    return bind(build_method("mvc", cage), np.array([[0.5, 0.5], [0.25, 0.75], [0.75, 0.25]]))


@pytest.mark.parametrize("F, match", [([[0, 1, 99]], "refers to vertex 99"), ([[-1, 0, 1]], "refers to vertex -1"),
                                      ([[0, 1, 2, 0]], r"\(m, 3\)"), (np.zeros((0, 3), int), r"\(m, 3\)"),
                                      ([[0, 1, 2.5]], "integer vertex indices")])
def test_export_checks_faces(tmp_path, F, match):
    from vbc.applications.export import export_binding

    with pytest.raises(VBCError, match=match):
        export_binding(tmp_path / "s.gltf", _binding(), F)
    assert not (tmp_path / "s.gltf").exists()


@pytest.mark.parametrize("kw, match", [(dict(frames=np.full((2, 4, 2), np.nan)), "NaN"),
                                       (dict(frames=np.zeros((0, 4, 2))), "no cages"),
                                       (dict(poses=[np.zeros((3, 2))]), "has 3 vertices"),
                                       (dict(fps="24"), "fps"), (dict(max_influences="x"), "max_influences")])
def test_export_checks_frames_poses_and_settings(tmp_path, kw, match):
    from vbc.applications.export import export_binding

    with pytest.raises(VBCError, match=match):
        export_binding(tmp_path / "s.gltf", _binding(), [[0, 1, 2]], **kw)
    assert not (tmp_path / "s.gltf").exists()


def test_point_cache_refuses_nothing_and_nan(tmp_path):
    from vbc.applications.export import write_pc2

    with pytest.raises(VBCError, match="no frames"):
        write_pc2(tmp_path / "a.pc2", [])
    with pytest.raises(VBCError, match="NaN"):
        write_pc2(tmp_path / "a.pc2", [np.full((3, 3), np.nan)])
    assert not (tmp_path / "a.pc2").exists()


def test_inbetween_and_animate_check_every_frame():
    from vbc.applications import animate_mesh, inbetween

    keys = np.stack([np.array(SQUARE, float), np.array(SQUARE, float) * 2])
    for n in (2.5, "5", 1):
        with pytest.raises(VBCError, match="n_frames"):
            inbetween(keys, n)
    with pytest.raises(VBCError, match="dtype complex"):
        inbetween(keys * 1j, 3)
    with pytest.raises(VBCError, match="NaN"):
        inbetween(np.where(keys == 2, np.nan, keys), 3)
    frames = inbetween(keys, 3)
    frames[2, 0, 0] = 1e35  # a later frame beyond the computable range is refused, not only frame 0
    with pytest.raises(VBCError):
        animate_mesh(_binding(), frames)


@pytest.mark.parametrize("F, kw, match", [(np.array([0.0, np.nan]), {}, "NaN"),
                                          (np.array([0.0, 1.0]), dict(vrange=(4, 0)), "lo <= hi"),
                                          (np.array([0.0, 1.0]), dict(vrange=(np.nan, 1)), "finite"),
                                          (np.zeros((2, 3, 1)), {}, "shape"), (np.zeros(0), {}, "shape"),
                                          (np.array(["a", "b"]), {}, "dtype")])
def test_values_to_colors_refuses_what_has_no_colour(F, kw, match):
    from vbc.applications import values_to_colors

    with pytest.raises(VBCError, match=match):
        values_to_colors(F, **kw)


def test_small_settings_checks(square_model, tmp_path):
    from vbc.applications import interpolate
    from vbc.applications.binding import Binding
    from vbc.coordinates import evaluate
    from vbc.metrics import sampled_energies
    from vbc.training import TrainConfig

    with pytest.raises(VBCError, match="h must be at most 0.25"):
        TrainConfig(h=10)
    with pytest.raises(VBCError, match="has no setting foo"):
        TrainConfig().with_overrides(foo=1)
    for bad in ("x", float("nan"), -1):
        with pytest.raises(VBCError, match="tol"):
            evaluate(square_model, np.array([[0.5, 0.5]]), tol=bad)
    for kw in (dict(n=0), dict(h=0), dict(h=-1), dict(batch=0), dict(seed=-1)):
        with pytest.raises(VBCError):
            sampled_energies(square_model, **kw)
    for dim in ("3", None, 0, 4):
        with pytest.raises(VBCError, match="dim must be 2 or 3"):
            vbc.read_points(tmp_path / "p.txt", dim)
    np.save(tmp_path / "x.npy", np.zeros(3))
    with pytest.raises(VBCError, match="not a vbc binding file"):
        Binding.load(tmp_path / "x.npy")
    with pytest.raises(VBCError, match="W must be an"):
        interpolate(np.zeros(4), np.ones(4))


def test_energies_check_their_arrays(square_model):
    from vbc.energies import smoothness_energy
    from vbc.metrics import arap_energy, dirichlet_energy, reference_mesh

    cage = square_model.cage
    V = np.array([[0.2, 0.2], [0.8, 0.2], [0.5, 0.8]])
    for F, match in (([[0, 1, 99]], "refers to vertex 99"), ([[0, 1, -1]], "refers to vertex -1"),
                     ([[0, 1]], "needs triangles.*or tetrahedra"), ([[0.5, 1, 2]], "integer vertex indices")):
        with pytest.raises(VBCError, match=match):
            arap_energy(square_model, cage.V, V, np.array(F))
    with pytest.raises(VBCError, match="mesh vertices"):
        arap_energy(square_model, cage.V, V[:, 0], np.array([[0, 1, 2]]))
    ref = reference_mesh(cage, h=0.2)
    with pytest.raises(VBCError, match="one row per mesh vertex"):
        dirichlet_energy(ref, square_model(ref.V)[:-1])
    with pytest.raises(VBCError, match="unknown energy"):
        smoothness_energy("bogus", None, None, None)


def _square_binding():
    from vbc.applications import Binding

    X = np.array([[0.5, 0.5], [0.2, 0.3]])
    W = build_method("mvc", vbc.make_cage(SQUARE))(X)
    return Binding, dict(W=W, X=X, cage_V=np.array(SQUARE, float), cage_F=[[0, 1], [1, 2], [2, 3], [3, 0]],
                         method="mvc")


@pytest.mark.parametrize("change, match", [
    ({"W": np.full((2, 4), np.nan)}, "NaN or infinite weights"),
    ({"W": [["a", "b", "c", "d"]] * 2}, "not an \\(n, K\\) matrix"),
    ({"X": np.array([0.5, 0.5])}, "points X: need a finite"),
    ({"X": np.array([[np.nan, 0.5], [0.2, 0.3]])}, "with NaN or inf"),
    ({"X": np.ones((2, 2), bool)}, "dtype bool"),
    ({"cage_V": np.ones((4, 5))}, "cage vertices: need a finite"),
    ({"cage_F": [[0, 1], [1, 9]]}, "indices in 0..3"),
    ({"cage_F": [[0, 1, 2]]}, "an \\(m, 2\\) array"),
    ({"cage_F": [[0.5, 1]]}, "integer vertex indices"),
])
def test_a_hand_built_binding_is_checked(change, match):
    Binding, kw = _square_binding()
    with pytest.raises(VBCError, match=match):
        Binding(**{**kw, **change})


def test_binding_deform_without_checks_still_checks_the_cage_shape():
    """check=False skips the finiteness tests, not the shape the kernels index by (a wrong K read
    memory past the cage array)."""
    Binding, kw = _square_binding()
    b = Binding(**kw)
    P = np.array(SQUARE, float) * 2
    assert np.allclose(b.deform(P, check=False), 2 * kw["X"])
    for bad in (P[:3], P[:, :1], np.vstack([P, P])):
        with pytest.raises(VBCError, match="the binding's cage is \\(4, 2\\)"):
            b.deform(bad, check=False)


def test_make_cage_3d_faces_are_checked_and_a_loop_never_drops_z():
    from vbc.errors import CageError

    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    for F, match in (([[0, 1, 9]], "refers to vertex 9, but the cage has 4"), ([[0, 1]], "needs triangles"),
                     ([[0, 1, 2.5]], "integer vertex indices"), ([0, 1, 2, 3], "needs \\(m, 3\\) faces")):
        with pytest.raises(CageError, match=match):
            vbc.make_cage(V, F=F)
    flat = vbc.make_cage([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], F=[0, 1, 2, 3])  # z = 0: a polygon
    assert flat.dim == 2


@pytest.mark.parametrize("ext, kw, match", [
    (".off", {"colors": np.ones((3, 3))}, "keeps no vertex colors"),
    (".stl", {"colors": np.ones((3, 3))}, "keeps no vertex colors"),
    (".ply", {"colors": np.full((3, 3), 2.0)}, "in \\[0, 1\\]"),
    (".obj", {"colors": np.ones((2, 3))}, "one per vertex"),
    (".ply", {"colors": np.full((3, 3), np.nan)}, "finite"),
    (".obj", {"V": np.full((3, 3), np.nan)}, "NaN or inf"),
    (".obj", {"F": [[0, 1, 5]]}, "refers to vertex 5"),
    (".ply", {"F": [[0, 1]]}, "needs triangles"),
])
def test_write_mesh_checks_vertices_faces_and_colors(tmp_path, ext, kw, match):
    from vbc.geometry import write_mesh

    args = {"V": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), "F": [[0, 1, 2]], **kw}
    with pytest.raises(VBCError, match=match):
        write_mesh(tmp_path / f"m{ext}", **args)
    assert not any(tmp_path.iterdir())


def test_registry_says_which_methods_are_defined_outside_the_cage(square_model):
    """A VBC model has coordinates only in its simplices (Method.outside is False): outside='allow'
    gives it no meaning, and a point outside is still refused by the model itself."""
    from vbc.errors import OutsideError
    from vbc.registry import defined_outside

    X = np.array([[0.5, 0.5], [2.0, 2.0]])
    assert not defined_outside(square_model) and defined_outside(build_method("mvc", square_model.cage))
    with pytest.raises(OutsideError):
        bind(square_model, X, outside="allow")
    b = bind(build_method("mvc", square_model.cage), X, outside="allow")
    assert np.allclose(b.W @ square_model.cage.V, X)


SQ = [[0, 0], [1, 0], [1, 1], [0, 1]]
TET = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]


@pytest.mark.parametrize("call, match", [
    (lambda: vbc.make_cage(TET, [[0, 1, 2], [0, 1]]), "not a rectangular array"),
    (lambda: vbc.make_cage(TET, [[0, 1, 2, 3]]), "needs triangles"),
    (lambda: vbc.make_cage(TET, np.array([[0, 1, 2**63 + 5]], np.uint64)), "vertex 9223372036854775813"),
    (lambda: __import__("vbc.geometry.cage").geometry.cage.make_polygons(SQ, []), "no loop given"),
    (lambda: __import__("vbc.geometry.cage").geometry.cage.make_polygons(SQ, None), "loops must be a list"),
    (lambda: __import__("vbc.geometry.cage").geometry.cage.make_polygons(SQ, [[[0, 1], [2, 3]]]), "1-D array"),
    (lambda: __import__("vbc.geometry.cage").geometry.cage.make_polygons([[0, 0], [1], [1, 1]], [[0, 1, 2]]),
     "not a rectangular array"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), coverage_samples=float("nan")), "coverage_samples"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), max_per_vertex=10**30), "max_per_vertex"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), tol="a"), "tol must be a finite number"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), tol=float("nan")), "tol must be a finite number"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), tol=1.0), r"tolerance in \(0, 0.001\]"),
    (lambda: build_virtual_simplices(vbc.make_cage(SQ), min_height="x"), "min_height must be a finite number"),
])
def test_cage_and_simplex_arguments_are_one_line_errors(call, match):
    """Each was a numpy or numba traceback (a ragged face list, loops that are not lists, NaN
    sample counts, an M_p past int64), or a wrong build blamed on the cage (tol = NaN kept one
    triangle of the square)."""
    with pytest.raises(VBCError, match=match):
        call()


def test_a_txt_cage_read_as_3d_is_refused(tmp_path):
    p = tmp_path / "sq.txt"
    p.write_text("0 0\n1 0\n1 1\n0 1\n")
    with pytest.raises(VBCError, match="a .txt cage is a 2D polygon, and dim=3"):
        vbc.read_cage(p, dim=3)
