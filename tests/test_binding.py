"""Binding and deformation: reproduction, affine invariance, Lagrange, sparse storage, files."""
import json

import numpy as np
import pytest

from vbc.applications import Binding, bind
from vbc.demo import bundled
from vbc.errors import CageError, ModelFileError, OutsideError
from vbc.geometry import make_cage, read_cage, read_deformed_cage, read_mesh
from vbc.registry import build_method

from .conftest import L_SHAPE, cube_mesh, data_path
from .deform_helpers import MeanValue2D, PiecewiseLinearCoords, SimplexCoords

TRI = np.array([[0.0, 0.0], [3.0, 0.5], [1.0, 2.5]])
TET = np.array([[0.0, 0, 0], [2, 0.2, 0], [0.3, 1.8, 0.1], [0.4, 0.5, 2.2]])
HEX = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 7)[:-1]]) * 5 + 1


def _inside(cage, rng, n=300):
    lo, hi = cage.V.min(0), cage.V.max(0)
    X = lo + (hi - lo) * rng.random((4 * n, cage.dim))
    return X[cage.contains(X, tol=-1e-6)][:n]


_BUILT = {}  # (method, cage) -> coordinates, built once per session (LBC takes seconds)


def _baseline(name, cage):
    key = (name, cage.V.tobytes())
    if key not in _BUILT:
        _BUILT[key] = build_method(name, cage)
    return _BUILT[key]


# (id, builder -> (coords, X))
def _case(kind, rng):
    if kind == "simplex-2d":
        c = make_cage(TRI)
        return SimplexCoords(c), _inside(c, rng)
    if kind == "simplex-3d":
        c = make_cage(TET, np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]))
        return SimplexCoords(c), _inside(c, rng)
    if kind == "pl-hexagon":
        c = make_cage(HEX)
        return PiecewiseLinearCoords(c), _inside(c, rng)
    if kind == "pl-cube":
        c = make_cage(*cube_mesh())
        return PiecewiseLinearCoords(c), _inside(c, rng)
    if kind == "mvc2d-L":
        c = make_cage(L_SHAPE)
        return MeanValue2D(c), _inside(c, rng)
    if kind == "mvc2d-gingerbread":
        c = read_cage(bundled("2d/gingerbread_cage.txt"))
        return MeanValue2D(c), read_mesh(bundled("2d/gingerbread_mesh.obj")).V
    if kind == "mvc2d-woody":
        c = read_cage(data_path("2d/woody_cage.txt"))
        return MeanValue2D(c), read_mesh(data_path("2d/woody_mesh.obj")).V
    if kind == "mvc-2d":
        c = read_cage(bundled("2d/gingerbread_cage.txt"))
        return _baseline("mvc", c), read_mesh(bundled("2d/gingerbread_mesh.obj")).V
    if kind == "mvc-3d":
        c = read_cage(bundled("3d/sphere_cage.obj"))
        return _baseline("mvc", c), read_mesh(bundled("3d/sphere_mesh.obj")).V
    if kind == "harmonic-2d":
        c = read_cage(bundled("2d/gingerbread_cage.txt"))
        return _baseline("harmonic", c), read_mesh(bundled("2d/gingerbread_mesh.obj")).V
    if kind == "lbc-2d":
        c = read_cage(bundled("2d/gingerbread_cage.txt"))
        return _baseline("lbc", c), read_mesh(bundled("2d/gingerbread_mesh.obj")).V
    raise AssertionError(kind)


EXACT = ["simplex-2d", "simplex-3d", "pl-hexagon", "pl-cube", "mvc2d-L", "mvc2d-gingerbread", "mvc2d-woody"]
BASELINES = ["mvc-2d", "mvc-3d", "harmonic-2d", "lbc-2d"]


def _rel(A, B, ref):
    return np.abs(A - B).max() / np.ptp(ref, axis=0).max()


@pytest.mark.parametrize("kind", EXACT + BASELINES)
def test_rest_cage_reproduces_mesh(kind, rng):
    coords, X = _case(kind, rng)
    b = bind(coords, X)
    assert _rel(b.deform(coords.cage.V), X, coords.cage.V) < 1e-5
    if kind in EXACT:
        assert _rel(b.deform(coords.cage.V), X, coords.cage.V) < 1e-10


@pytest.mark.parametrize("kind", EXACT + BASELINES)
def test_affine_cage_map_moves_mesh_by_same_map(kind, rng):
    coords, X = _case(kind, rng)
    b = bind(coords, X)
    d = coords.cage.dim
    A = np.eye(d) + 0.4 * rng.standard_normal((d, d))
    t = rng.standard_normal(d) * 10
    got = b.deform(coords.cage.V @ A.T + t)
    assert _rel(got, X @ A.T + t, X @ A.T + t) < 1e-5


@pytest.mark.parametrize("kind", EXACT + BASELINES)
def test_cage_vertices_map_to_deformed_positions(kind, rng):
    coords, _ = _case(kind, rng)
    cage = coords.cage
    b = bind(coords, cage.V)
    Vd = cage.V + rng.standard_normal(cage.V.shape) * 0.1 * np.ptp(cage.V, axis=0).max()
    assert _rel(b.deform(Vd), Vd, cage.V) < 1e-5


def test_sparse_storage_keeps_negative_mvc_weights(rng):
    coords, X = _case("mvc2d-gingerbread", rng)
    W = coords(X)
    assert W.min() < -1e-3  # concave cage: MVC weights go negative
    b = bind(coords, X)
    assert b.W.data.min() < -1e-3
    assert np.abs(b.W.toarray() - W).max() <= 1e-12


def test_prune_drops_only_negligible_weights(rng):
    coords, X = _case("pl-hexagon", rng)
    b = bind(coords, X)
    W = coords(X)
    assert b.W.nnz == int((np.abs(W) > 1e-12).sum())
    assert b.W.nnz <= 3 * len(X)  # piecewise linear: at most d+1 non-zeros per point
    assert b.density < 0.6


def test_dense_and_sparse_paths_agree(rng):
    coords, X = _case("mvc2d-gingerbread", rng)  # dense W -> dense kernel
    b = bind(coords, X)
    Vd = coords.cage.V + rng.standard_normal(coords.cage.V.shape)
    assert b.density > 0.6
    assert np.allclose(b.deform(Vd), b.W @ Vd, rtol=0, atol=1e-10)
    coords, X = _case("pl-cube", rng)  # sparse W -> CSR kernel
    b = bind(coords, X)
    Vd = coords.cage.V + rng.standard_normal(coords.cage.V.shape)
    assert np.allclose(b.deform(Vd), b.W @ Vd, rtol=0, atol=1e-12)


def test_deformed_cage_with_wrong_vertex_count_is_refused(rng):
    coords, X = _case("pl-hexagon", rng)
    b = bind(coords, X)
    with pytest.raises(CageError, match="vertices but the rest cage has 6"):
        b.deform(coords.cage.V[:-1])
    with pytest.raises(CageError, match="NaN"):
        b.deform(np.full_like(coords.cage.V, np.nan))


def test_points_outside_the_cage_are_refused(rng):
    coords, X = _case("pl-hexagon", rng)
    with pytest.raises(OutsideError):
        bind(coords, np.vstack([X, [[100.0, 100.0]]]))


class _RefusesFarPoints:
    """Coordinates that, as a model does, name the points they refuse by their index in the call
    (``plain``: in a message of their own, as a method outside vbc may)."""

    def __init__(self, coords, plain: bool = False):
        self.coords, self.cage, self.name, self.plain = coords, coords.cage, "refuses-far", plain

    def __call__(self, X):
        bad = np.flatnonzero(X[:, 0] > 3.0)
        if bad.size and self.plain:
            raise OutsideError(f"{bad.size} points refused at {bad[:10].tolist()}", bad)
        if bad.size:
            raise OutsideError.listing(f"{bad.size} points lie in no virtual simplex; first indices "
                                       f"{OutsideError.FIRST}", bad)
        return self.coords(X)


def test_a_refused_point_is_named_by_its_index_in_the_mesh_not_in_its_batch(rng):
    coords, X = _case("pl-hexagon", rng)
    X = X[X[:, 0] <= 3.0][:50]
    X[[33, 37]] = [3.5, 1.0]  # inside the hexagon; the method refuses them
    with pytest.raises(OutsideError, match=r"among points 30-39: 2 points .* first indices \[33, 37\]") as e:
        bind(_RefusesFarPoints(coords), X, batch_size=10)
    assert e.value.indices.tolist() == [33, 37]
    with pytest.raises(OutsideError, match=r"among points 28-34: 1 points .* first indices \[33\]$") as e:
        bind(_RefusesFarPoints(coords), X, batch_size=7)
    assert e.value.indices.tolist() == [33]
    # a message vbc did not make is not rewritten: it says where its indices count from
    with pytest.raises(OutsideError, match=r"^among points 30-39 \(the indices below count from point 30\): "
                                           r"2 points refused at \[3, 7\]$") as e:
        bind(_RefusesFarPoints(coords, plain=True), X, batch_size=10)
    assert e.value.indices.tolist() == [33, 37]


def test_save_load_roundtrip(tmp_path, rng):
    coords, X = _case("mvc2d-gingerbread", rng)
    b = bind(coords, X)
    p = tmp_path / "b.npz"
    b.save(p)
    c = Binding.load(p)
    assert (c.W != b.W).nnz == 0 and np.array_equal(c.X, b.X)
    assert np.array_equal(c.cage_V, b.cage_V) and np.array_equal(c.cage_F, b.cage_F)
    assert c.method == "mvc2d" and c.meta["reproduction_error"] < 1e-10
    Vd = coords.cage.V * 1.5
    assert np.array_equal(c.deform(Vd), b.deform(Vd))
    assert [q.name for q in tmp_path.iterdir()] == ["b.npz"]  # no temp files left


def _rewrite(src, dst, **changes):
    with np.load(src, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    np.savez(dst, **d)


def test_corrupt_foreign_and_newer_files_raise_model_file_error(tmp_path, rng):
    coords, X = _case("pl-hexagon", rng)
    good = tmp_path / "good.npz"
    bind(coords, X).save(good)
    meta = json.loads(str(np.load(good)["meta"][()]))
    cases = {}
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[:200])
    cases[trunc] = "corrupt"
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file at all")
    cases[junk] = "corrupt"
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.zeros(3))
    cases[foreign] = "not a vbc binding"
    newer = tmp_path / "newer.npz"
    _rewrite(good, newer, meta=np.array(json.dumps({**meta, "version": 99})))
    cases[newer] = "newer"
    missing = tmp_path / "missing.npz"
    _rewrite(good, missing, W_indptr=None)
    cases[missing] = "missing W_indptr"
    badidx = tmp_path / "badidx.npz"
    with np.load(good) as z:
        _rewrite(good, badidx, W_indices=z["W_indices"] + 100)
    cases[badidx] = "corrupt"
    objarr = tmp_path / "pickled.npz"
    _rewrite(good, objarr, X=np.array([object()], dtype=object))
    cases[objarr] = "corrupt"
    for p, msg in cases.items():
        with pytest.raises(ModelFileError, match=msg):
            Binding.load(p)


def test_read_deformed_cage_formats(tmp_path):
    cage = make_cage(HEX)
    Vd = HEX[:, ::-1] * 2.0  # reflected: orientation flips, still accepted
    (tmp_path / "d.txt").write_text("\n".join(f"{x} {y}" for x, y in Vd) + "\n")
    np.save(tmp_path / "d.npy", Vd)
    (tmp_path / "d.obj").write_text("".join(f"v {x} {y} 0\n" for x, y in Vd) + "l 1 2 3 4 5 6 1\n")
    for ext in ("txt", "npy", "obj"):
        assert np.allclose(read_deformed_cage(tmp_path / f"d.{ext}", cage), Vd)
    # a self-intersecting deformed cage is legitimate
    twisted = HEX.copy()
    twisted[[0, 3]] = twisted[[3, 0]]
    np.save(tmp_path / "t.npy", twisted)
    assert np.allclose(read_deformed_cage(tmp_path / "t.npy", cage), twisted)
    np.save(tmp_path / "short.npy", Vd[:5])
    with pytest.raises(CageError, match="5 vertices but the rest cage has 6"):
        read_deformed_cage(tmp_path / "short.npy", cage)


def test_read_deformed_3d_cage_from_data():
    cage = read_cage(bundled("3d/bishop_cage.obj"))
    Vd = read_deformed_cage(bundled("3d/bishop_cage_deformed.obj"), cage)
    assert Vd.shape == cage.V.shape and not np.allclose(Vd, cage.V)
    rest = read_cage(data_path("3d/armadillo_cage.obj"))
    for k in (1, 7):  # some of these files carry vertices only
        assert read_deformed_cage(data_path(f"3d/armadillo_cage_deformed_{k}.obj"), rest).shape == (110, 3)
