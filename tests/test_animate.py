"""Animation: inbetweening, headless frames of a bound mesh, GIF/MP4 and frame folders."""
import os

import numpy as np
import pytest

from vbc.applications import animate_mesh, bind, inbetween, write_frames_dir, write_video
from vbc.applications.animate import ffmpeg_exe
from vbc.demo import bundled
from vbc.errors import VBCError
from vbc.geometry import make_cage, read_cage, read_mesh
from vbc.viz.render import FrameRenderer

from .conftest import cube_mesh
from .deform_helpers import MeanValue2D, PiecewiseLinearCoords


@pytest.fixture
def keys(rng):
    return rng.standard_normal((4, 6, 2))


@pytest.mark.parametrize("method", ["linear", "catmull-rom"])
def test_inbetween_passes_through_keys(keys, method):
    C = inbetween(keys, 3 * 3 + 1, method)  # keys land on frames 0, 3, 6, 9
    assert C.shape == (10, 6, 2)
    assert np.allclose(C[::3], keys, atol=1e-12)


def test_linear_inbetween_is_piecewise_linear(keys):
    C = inbetween(keys, 7, "linear")
    assert np.allclose(C[1], (keys[0] + keys[1]) / 2)


def test_catmull_rom_of_two_keys_is_linear(keys):
    assert np.allclose(inbetween(keys[:2], 9, "catmull-rom"), inbetween(keys[:2], 9, "linear"))


def test_catmull_rom_is_c1_at_keys(keys):
    def second_diff(C):
        return np.abs(C[2:] - 2 * C[1:-1] + C[:-2]).max(axis=(1, 2))  # at frames 1..T-2

    at_keys = np.array([60, 120]) - 1
    d2 = second_diff(inbetween(keys, 60 * 3 + 1, "catmull-rom"))
    others = np.delete(d2, at_keys)
    assert d2[at_keys].max() <= 1.5 * others.max()  # no kink: like anywhere else, O(h^2)
    d2 = second_diff(inbetween(keys, 60 * 3 + 1, "linear"))
    assert np.delete(d2, at_keys).max() < 1e-12 < d2[at_keys].min()  # linear: kinks at keys


def test_loop_returns_to_first_key(keys):
    C = inbetween(keys, 12, "catmull-rom", loop=True)
    assert np.allclose(C[0], keys[0]) and np.allclose(C[3], keys[1]) and np.allclose(C[9], keys[3])
    C = inbetween(keys, 240, "catmull-rom", loop=True)  # 60 frames per segment, cyclic
    d2 = np.abs(np.roll(C, -1, 0) - 2 * C + np.roll(C, 1, 0)).max(axis=(1, 2))
    smooth = np.delete(d2, [0, 60, 120, 180])
    assert d2[0] <= 1.5 * smooth.max()  # no kink where the loop closes


def test_inbetween_errors(keys):
    with pytest.raises(VBCError, match="two keyframe"):
        inbetween(keys[:1], 10)
    with pytest.raises(VBCError, match="at least 2 frames"):
        inbetween(keys, 1)


def test_animate_mesh_deforms_each_frame(rng):
    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    b = bind(MeanValue2D(cage), mesh.V)
    k2 = cage.V * 1.3 + 4.0
    frames = animate_mesh(b, inbetween(np.stack([cage.V, k2]), 5))
    assert frames.shape == (5, len(mesh.V), 2)
    assert np.allclose(frames[0], mesh.V, atol=1e-8)
    assert np.allclose(frames[-1], mesh.V * 1.3 + 4.0, atol=1e-8)
    assert np.allclose(frames[2], mesh.V * 1.15 + 2.0, atol=1e-8)  # affine all the way


# convex hexagon, long in x: with piecewise-linear coordinates, moving its right corner (4, 1)
# moves only the mesh in the triangles at that corner
HEXAGON = np.array([[0.0, 0.0], [2.0, -0.2], [4.0, 0.0], [4.0, 1.0], [2.0, 1.2], [0.0, 1.0]])


def test_frames_change_only_where_the_cage_moved():
    from scipy.spatial import Delaunay

    cage = make_cage(HEXAGON)
    g = np.stack(np.meshgrid(np.linspace(0.1, 3.9, 39), np.linspace(0.1, 0.9, 9)), -1).reshape(-1, 2)
    F = Delaunay(g).simplices
    b = bind(PiecewiseLinearCoords(cage), g)
    moved = cage.V.copy()
    moved[3] += [0.3, 0.4]
    cages = inbetween(np.stack([cage.V, moved]), 2)
    frames = animate_mesh(b, cages)
    r = FrameRenderer(F, frames, cage_E=cage.edges(), cages=cages, size=200)
    im0, im1 = r.render(frames[0], cages[0]), r.render(frames[1], cages[1])
    # leftmost point of what moved: the mesh triangles with a moving vertex, the cage edges at vertex 3
    mv = np.abs(frames[1] - frames[0]).max(1) > 0
    touched = np.concatenate([frames[:, F[mv[F].any(1)]].reshape(-1, 2), cages[:, [2, 3, 4]].reshape(-1, 2)])
    col = int(r.pixel(touched)[:, 0].min())
    assert 40 < col < 150  # a real unmoved part and a real moved part
    np.testing.assert_array_equal(im0[:, : col - 4], im1[:, : col - 4])  # 4 px: line and marker widths
    assert (im0[:, col:] != im1[:, col:]).any(-1).mean() > 0.02
    assert im0.std() > 5  # not a blank frame


def test_3d_frame_shows_the_mesh_in_its_colours():
    V, F = cube_mesh()
    c3 = make_cage(V, F)
    inner = read_mesh(bundled("3d/sphere_mesh.obj"))
    r = FrameRenderer(inner.F, inner.V[None], cage_E=c3.edges(), size=80, max_faces=300,
                      color=np.tile([0.9, 0.1, 0.1], (len(inner.V), 1)))
    img = r.render(inner.V, None)
    assert img.shape == (80, 80, 3) and img.dtype == np.uint8
    red = (img[..., 0].astype(int) - img[..., 1] > 60)
    assert 0.1 < red.mean() < 0.9  # the red sphere shows, on a background
    c, row = np.round(r.pixel(inner.V.mean(0, keepdims=True))[0]).astype(int)
    assert red[row, c]  # at the sphere's centre


def test_write_gif_has_all_frames(tmp_path):
    from PIL import Image

    ims = [np.full((32, 40, 3), 40 * i, np.uint8) for i in range(5)]
    write_video(tmp_path / "a.gif", ims, fps=10)
    with Image.open(tmp_path / "a.gif") as g:
        assert g.n_frames == 5 and g.size == (40, 32)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif"]


def test_write_mp4(tmp_path):
    try:
        ffmpeg_exe()
    except VBCError:
        pytest.skip("no ffmpeg (pip install imageio-ffmpeg)")
    ims = [np.full((33, 41, 3), 40 * i, np.uint8) for i in range(6)]
    write_video(tmp_path / "a.mp4", ims, fps=12)
    data = (tmp_path / "a.mp4").read_bytes()
    assert len(data) > 100 and b"ftyp" in data[:16]


def test_unknown_video_format_is_refused(tmp_path):
    with pytest.raises(VBCError, match="use .gif or .mp4"):
        write_video(tmp_path / "a.avi", [np.zeros((4, 4, 3), np.uint8)])


def test_frames_dir_is_written_atomically_and_replaced(tmp_path, rng):
    V, F = cube_mesh()
    frames = np.stack([V, V * 2, V * 3])
    out = tmp_path / "frames"
    names = write_frames_dir(out, frames, F)
    assert [p.name for p in names] == ["frame_0000.obj", "frame_0001.obj", "frame_0002.obj"]
    assert np.allclose(read_mesh(out / "frame_0002.obj").V, V * 3)
    os.chmod(out, 0o750)
    write_frames_dir(out, frames[:2] * 5, F)  # an earlier run's frames are replaced, the extra one removed
    assert sorted(p.name for p in out.iterdir()) == ["frame_0000.obj", "frame_0001.obj"]
    assert np.allclose(read_mesh(out / "frame_0001.obj").V, V * 10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]  # no temp folders left
    assert (out.stat().st_mode & 0o777) == 0o750  # the same folder, not a new one


def test_frames_dir_never_touches_other_files(tmp_path):
    """A folder holding anything but frame files is refused before a frame is written (it used to be
    replaced, deleting the caller's files); so is a folder that cannot be written."""
    V, F = cube_mesh()
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("precious")
    (out / "frame_0000.obj").write_text("an earlier frame")
    with pytest.raises(VBCError, match="holds other files \\(notes.txt, sub\\)"):
        write_frames_dir(out, np.stack([V, V]), F)
    assert sorted(p.name for p in out.iterdir()) == ["frame_0000.obj", "notes.txt", "sub"]
    assert (out / "frame_0000.obj").read_text() == "an earlier frame"
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        with pytest.raises(VBCError, match="not writable"):
            write_frames_dir(ro / "frames", np.stack([V]), F)


def test_frames_dir_failure_leaves_nothing(tmp_path):
    V, F = cube_mesh()
    bad = np.stack([V, V])

    def boom(_):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_frames_dir(tmp_path / "frames", bad, F, progress=boom)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fps", [0.001, 0.0015, 60, 1000])
def test_gif_refuses_frame_rates_it_cannot_hold(tmp_path, fps):
    """A GIF's frame delay is 20 ms to 655.35 s (1/100 s units; browsers show shorter ones as 100 ms):
    frame rates outside it are refused in one line, not a Pillow traceback or a silent 50 fps."""
    ims = [np.zeros((8, 8, 3), np.uint8)] * 2
    with pytest.raises(VBCError, match="a GIF holds .* frames per second"):
        write_video(tmp_path / "a.gif", ims, fps=fps)
    assert not any(tmp_path.iterdir())
    write_video(tmp_path / "b.gif", [np.zeros((8, 8, 3), np.uint8), np.ones((8, 8, 3), np.uint8)],
                fps=0.002)  # a 500 s frame is fine
    with pytest.raises(VBCError, match="2 equal frames in a row"):  # merged by Pillow into one of 1,000 s
        write_video(tmp_path / "c.gif", ims, fps=0.002)


# --------------------------------------------------------------------------- streaming
@pytest.fixture
def gingerbread_frames():
    from vbc.applications.animate import DeformedFrames

    cage = read_cage(bundled("2d/gingerbread_cage.txt"))
    mesh = read_mesh(bundled("2d/gingerbread_mesh.obj"))
    b = bind(MeanValue2D(cage), mesh.V)
    cages = inbetween(np.stack([cage.V, cage.V * 1.3 + 4.0, cage.V[::-1][np.r_[-1, : len(cage.V) - 1]]]), 9,
                      "catmull-rom")
    return DeformedFrames(b, cages), animate_mesh(b, cages), mesh.F


def test_deformed_frames_are_the_animated_meshes_read_one_at_a_time(gingerbread_frames):
    from vbc.applications.animate import DeformedFrames

    lazy, frames, _ = gingerbread_frames
    assert len(lazy) == 9 and lazy.reads == 0  # nothing deformed until read
    for a, b in zip(lazy, frames, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(lazy[-1], frames[-1])
    assert lazy.reads == 10 and lazy.ms_per_frame >= 0
    cages = [c for c in lazy.cages]
    cages[7] = np.where(cages[7] == cages[7].max(), np.nan, cages[7])
    with pytest.raises(VBCError, match="NaN"):  # every cage is checked up front, not when its frame is read
        DeformedFrames(lazy.binding, cages)


def test_point_caches_and_frame_folders_read_each_frame_once(gingerbread_frames, tmp_path):
    """Streamed from DeformedFrames, a PC2 / USD cache / frame folder is the file of the stacked
    array, byte for byte, and each frame is deformed exactly once."""
    from vbc.applications.animate import write_point_cache

    lazy, frames, F = gingerbread_frames
    exts = [".pc2"]
    try:
        import pxr  # noqa: F401

        exts.append(".usda")
    except ImportError:
        pass
    for ext in exts:
        reads = lazy.reads
        write_point_cache(tmp_path / f"lazy{ext}", lazy, F, fps=12)
        assert lazy.reads - reads == len(frames)
        write_point_cache(tmp_path / f"array{ext}", frames, F, fps=12)
        assert (tmp_path / f"lazy{ext}").read_bytes() == (tmp_path / f"array{ext}").read_bytes()
    reads = lazy.reads
    write_frames_dir(tmp_path / "lazy", lazy, F)
    assert lazy.reads - reads == len(frames)
    write_frames_dir(tmp_path / "array", frames, F)
    for i in range(len(frames)):
        name = f"frame_{i:04d}.obj"
        assert (tmp_path / "lazy" / name).read_bytes() == (tmp_path / "array" / name).read_bytes()


def test_a_cache_frame_of_another_size_or_beyond_float32_leaves_no_file(tmp_path):
    from vbc.applications.animate import write_point_cache

    V, F = cube_mesh()
    for ext in (".pc2", ".usda") if _has_usd() else (".pc2",):
        with pytest.raises(VBCError, match="frame 2 has 7 points, frame 0 8"):
            write_point_cache(tmp_path / f"a{ext}", (v for v in [V, V, V[:7]]), F)
        with pytest.raises(VBCError, match="frame 1 contains NaN or infinite .*float32"):
            write_point_cache(tmp_path / f"a{ext}", [V, V * 1e39], F)
    assert list(tmp_path.iterdir()) == []


def _has_usd() -> bool:
    try:
        import pxr  # noqa: F401
    except ImportError:
        return False
    return True


def test_a_renderer_and_a_video_read_from_a_stream_match_the_array(gingerbread_frames, tmp_path):
    lazy, frames, F = gingerbread_frames
    r_array = FrameRenderer(F, frames, size=64)
    r_lazy = FrameRenderer(F, iter(lazy), size=64)  # one pass for the view box
    np.testing.assert_array_equal(r_lazy.lo, r_array.lo)
    np.testing.assert_array_equal(r_lazy.hi, r_array.hi)
    images = [r_array.render(V) for V in frames]
    write_video(tmp_path / "array.gif", images, fps=10)
    write_video(tmp_path / "lazy.gif", (r_lazy.render(V) for V in lazy), fps=10)
    assert (tmp_path / "lazy.gif").read_bytes() == (tmp_path / "array.gif").read_bytes()
    with pytest.raises(VBCError, match="no frames to render"):
        FrameRenderer(F, iter(()))


@pytest.mark.parametrize("ext", [".gif", ".mp4"])
def test_a_video_frame_of_another_size_or_a_failing_frame_leaves_no_file(tmp_path, ext):
    if ext == ".mp4":
        try:
            ffmpeg_exe()
        except VBCError:
            pytest.skip("no ffmpeg (pip install imageio-ffmpeg)")
    ims = [np.zeros((16, 16, 3), np.uint8), np.ones((16, 16, 3), np.uint8), np.zeros((16, 18, 3), np.uint8)]
    with pytest.raises(VBCError, match="frame 2 is 18x16 pixels, frame 0 16x16"):
        write_video(tmp_path / f"a{ext}", iter(ims), fps=10)

    def failing():
        yield ims[0]
        yield ims[1]
        raise RuntimeError("renderer failed")

    with pytest.raises(RuntimeError, match="renderer failed"):
        write_video(tmp_path / f"a{ext}", failing(), fps=10)
    with pytest.raises(VBCError, match="no frames to write"):
        write_video(tmp_path / f"a{ext}", iter(()), fps=10)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("exe", ["/nonexistent/ffmpeg", "{tmp}"])
def test_an_ffmpeg_path_that_cannot_run_is_named_before_rendering(tmp_path, monkeypatch, exe):
    """imageio-ffmpeg returns $IMAGEIO_FFMPEG_EXE as given: the MP4 failed after every frame was
    rendered, as 'writing failed (No such file or directory) ... free disk space'."""
    pytest.importorskip("imageio_ffmpeg")
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", exe.format(tmp=tmp_path))  # a path that is missing, or a folder
    with pytest.raises(VBCError, match="is not a program that can run; fix or unset IMAGEIO_FFMPEG_EXE"):
        ffmpeg_exe()
