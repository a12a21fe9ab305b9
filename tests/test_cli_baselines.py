"""``vbc coords`` and ``vbc compare``: outputs, exit codes, outside points, JSON, figure."""
import json

import numpy as np
import pytest

from .conftest import L_SHAPE, SQUARE, error_line, run_cli


@pytest.fixture
def square_file(tmp_path):
    p = tmp_path / "square.txt"
    np.savetxt(p, SQUARE * 10)  # user units: a 10 x 10 square
    return p


@pytest.mark.parametrize("method", ["mvc", "harmonic", "lbc"])
def test_coords_writes_n_by_k_float32(tmp_path, capsys, square_file, method):
    pts = tmp_path / "p.npy"
    np.save(pts, np.array([[5.0, 5.0], [2.0, 3.0], [0.0, 0.0]]))
    out = tmp_path / "W.npy"
    h = [] if method == "mvc" else ["--h", "0.2"]  # mvc has no mesh: --h is refused there
    rc, _, _ = run_cli(["coords", method, str(square_file), str(pts), "-o", str(out), *h, "-q"], capsys)
    assert rc == 0
    W = np.load(out)
    assert W.shape == (3, 4) and W.dtype == np.float32
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-6)
    np.testing.assert_allclose(W[2], [1, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(W @ (SQUARE * 10), np.load(pts), atol=1e-4)


def test_coords_outside_points_exit_2_or_nan(tmp_path, capsys, square_file):
    pts = tmp_path / "p.txt"
    np.savetxt(pts, [[5, 5], [11, 5], [5, -3]])
    out = tmp_path / "W.npy"
    rc, _, err = run_cli(["coords", "mvc", str(square_file), str(pts), "-o", str(out)], capsys)
    msg = error_line(err)
    assert rc == 2 and "2 of 3 points" in msg and "1, 2" in msg and "--outside nan" in msg
    assert not out.exists()
    rc, o, _ = run_cli(["coords", "mvc", str(square_file), str(pts), "-o", str(out), "--outside", "nan",
                    "--json", "--float64"], capsys)
    assert rc == 0 and json.loads(o)["outside"] == 2
    W = np.load(out)
    assert W.dtype == np.float64 and np.isnan(W[1:]).all() and np.isfinite(W[0]).all()


def test_coords_bad_output_path(tmp_path, capsys, square_file):
    pts = tmp_path / "p.npy"
    np.save(pts, np.array([[5.0, 5.0]]))
    rc, _, err = run_cli(["coords", "mvc", str(square_file), str(pts), "-o", str(tmp_path / "W.txt")], capsys)
    assert rc == 2 and "use .npy" in error_line(err)


def test_compare_json_and_figure(tmp_path, capsys):
    cage = tmp_path / "L.txt"
    np.savetxt(cage, L_SHAPE)
    png = tmp_path / "fig.png"
    rc, out, _ = run_cli(["compare", str(cage), "--h", "0.2", "--ref-h", "0.1", "--figure", str(png),
                      "--deformed", str(cage), "--json"], capsys)
    assert rc == 0
    d = json.loads(out)
    assert set(d["methods"]) == {"mvc", "harmonic", "lbc"}
    assert d["methods"]["mvc"]["min_W"] < 0 <= d["methods"]["harmonic"]["min_W"] + 1e-12
    assert d["methods"]["lbc"]["tv"] < d["methods"]["harmonic"]["tv"]
    assert abs(d["methods"]["harmonic"]["arap"]) < 1e-20
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_table_and_bad_method(tmp_path, capsys, square_file):
    rc, out, _ = run_cli(["compare", str(square_file), "--methods", "mvc,harmonic", "--h", "0.25",
                      "--ref-h", "0.1", "--no-figure"], capsys)
    assert rc == 0 and "total variation" in out and "harmonic" in out and "lbc" not in out
    rc, _, err = run_cli(["compare", str(square_file), "--methods", "mvc,foo", "--no-figure"], capsys)
    assert rc == 2 and "foo" in error_line(err)


def test_coords_warns_when_float32_weights_cannot_reproduce_a_far_cage(tmp_path, capsys):
    """A unit square 1e5 from the origin: float32 weights leave W V - x near 1e-3 of its size, so the
    write says so (and how to fix it); float64 or a cage near the origin writes without a warning."""
    for offset, flags, warned in ((1e5, [], True), (1e5, ["--float64"], False), (0.0, [], False)):
        cage = tmp_path / "far.txt"
        np.savetxt(cage, SQUARE + offset)
        pts = tmp_path / "p.npy"
        X = np.array([[0.3, 0.6], [0.71, 0.2]]) + offset
        np.save(pts, X)
        out = tmp_path / "W.npy"
        rc, _, err = run_cli(["coords", "mvc", str(cage), str(pts), "-o", str(out), "-q", *flags], capsys)
        assert rc == 0 and ("vbc: warning: the cage lies 1e+05 of its sizes from the origin" in err) == warned, err
        if warned:
            assert "--float64" in err and err.count("\n") == 1
            assert np.abs(np.load(out).astype(np.float64) @ (SQUARE + offset) - X).max() > 1e-4  # the reason
