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
