"""Failures outside the input files: unwritable outputs, unsupported devices, flags checked
only deep inside, coordinates beyond the computable range and OBJ index mistakes. Each gives
one ``vbc: error`` line and exit code 2, and leaves no output file."""
import importlib.util
import os

import numpy as np
import pytest

from vbc.demo import bundled
from vbc.errors import VBCError

from .conftest import error_line, run_cli

CAGE = bundled("2d/gingerbread_cage.txt")
MESH = bundled("2d/gingerbread_mesh.obj")
SQUARE = "0 0\n1 0\n1 1\n0 1\n"


def _points(tmp_path, dim=2):
    p = tmp_path / ("p.txt" if dim == 2 else "p3.txt")
    p.write_text("150 150\n" if dim == 2 else "0 0 0\n")
    return p


def _expect(argv, capsys, match):
    rc, _, err = run_cli(argv, capsys)
    assert rc == 2, err
    assert match in error_line(err), err


def test_disk_full_is_one_line_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    # a writer that fails mid-file (ENOSPC), as on a full disk
    import vbc.geometry.io as io

    def full(fh, A):
        fh.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(io.np, "save", full)
    out = tmp_path / "c.npy"
    _expect(["coords", "mvc", CAGE, _points(tmp_path), "-o", out], capsys, "No space left on device")
    assert sorted(os.listdir(tmp_path)) == ["p.txt"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_folder_is_refused_before_any_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        sq = tmp_path / "sq.txt"
        sq.write_text(SQUARE)
        _expect(["fit", sq, "--steps", "2", "-o", ro / "m.vbc"], capsys, "cannot write there")
        assert os.listdir(ro) == []
    finally:
        ro.chmod(0o755)


def test_write_check_catches_what_permissions_miss(tmp_path, monkeypatch):
    # a read-only mount or a pseudo file system: the folder exists, creating a file fails
    import tempfile

    from vbc.cli.common import check_output_path

    def refuse(*a, **k):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(VBCError, match="Read-only file system"):
        check_output_path(tmp_path / "m.vbc", (".vbc",))


def test_os_errors_outside_the_writers_are_one_line(capsys, monkeypatch):
    # e.g. a batch's output folder or an animation's frame folder that cannot be created
    from vbc import cli

    def fail(args):
        raise PermissionError(13, "Permission denied", "/somewhere/out")

    monkeypatch.setattr(cli, "build_parser", lambda: _Parser(fail))
    rc, _, err = run_cli(["x"], capsys)
    assert rc == 2 and "/somewhere/out: Permission denied" in error_line(err)


class _Parser:
    def __init__(self, func):
        self.func = func

    def parse_known_args(self, argv):
        import argparse

        return argparse.Namespace(func=self.func), []


@pytest.mark.parametrize("device", ["mps", "meta", "xla", "cpu:1"])
def test_unsupported_devices_are_refused(tmp_path, capsys, device):
    sq = tmp_path / "sq.txt"
    sq.write_text(SQUARE)
    _expect(["fit", sq, "--steps", "2", f"--device={device}", "-o", tmp_path / "m.vbc"], capsys, "unsupported device")
    assert not (tmp_path / "m.vbc").exists()


@pytest.mark.parametrize("flags, match", [
    (["--values", "random", "--seed", "-5"], "seed"),
    (["--cmap", "nonsense"], "unknown colormap"),
])
def test_interpolate_flags(tmp_path, capsys, flags, match):
    vals = tmp_path / "v.txt"
    K = len(np.loadtxt(CAGE))
    vals.write_text("\n".join(str(i) for i in range(K)) + "\n")
    argv = ["interpolate", "--coords", "mvc", "--cage", CAGE, MESH, "-o", tmp_path / "i.ply"]
    _expect(argv + (flags if "--values" in flags else ["--values", vals] + flags), capsys, match)
    assert not (tmp_path / "i.ply").exists()


@pytest.mark.parametrize("res", ["0", "-1", "1"])
def test_plot_resolution_is_checked(tmp_path, capsys, res):
    _expect(["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--vertices", "0", "--resolution", res,
             "-o", tmp_path / "c.png"], capsys, "--resolution")
    assert not (tmp_path / "c.png").exists()


@pytest.mark.parametrize("scale, match", [(1e-300, "spans only"), (1e-310, "spans only"), (1e300, "exceed")])
def test_cages_beyond_the_computable_range(tmp_path, capsys, scale, match):
    p = tmp_path / "c.txt"
    np.savetxt(p, np.loadtxt(CAGE) / 300 * scale)
    _expect(["simplices", "-q", p], capsys, match)


def test_huge_deformed_cage_is_refused(tmp_path, capsys):
    d = tmp_path / "d.txt"
    np.savetxt(d, np.loadtxt(CAGE) * 1e300)
    _expect(["deform", "--coords", "mvc", "--cage", CAGE, MESH, d, "-o", tmp_path / "o.obj"], capsys, "exceed")


def test_obj_index_zero(tmp_path, capsys):
    tet = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
    p = tmp_path / "t.obj"
    p.write_text(tet + "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 0\n")
    _expect(["simplices", "-q", p], capsys, "OBJ indices start at 1")
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 0 1 2 3\n")
    _expect(["simplices", "-q", p], capsys, "OBJ indices start at 1")


def test_2d_obj_vertex_off_the_loop(tmp_path, capsys):
    p = tmp_path / "c.obj"
    p.write_text("v 0 0 0\nv 9 9 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nl 1 3 4 5 1\n")
    _expect(["coords", "mvc", p, _points(tmp_path), "-o", tmp_path / "c.npy"], capsys, "vertices [2] (1-based)")


@pytest.mark.parametrize("ext", ["stl", "off"])
def test_interpolate_to_a_format_without_colours_is_refused(tmp_path, capsys, ext):
    out = tmp_path / f"i.{ext}"
    _expect(["interpolate", "--coords", "mvc", "--cage", CAGE, MESH, "--values", "random", "-o", out],
            capsys, "unknown output format")
    assert not out.exists()


@pytest.mark.parametrize("what", ["coords", "tv"])
def test_plot_size_too_narrow_for_the_colour_bar(tmp_path, capsys, what):
    out = tmp_path / "x.png"
    argv = (["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--vertices", "0"] if what == "coords"
            else ["plot", "tv", _tiny_model(tmp_path, capsys)])
    _expect(argv + ["--size", "64x64", "-o", out], capsys, "too narrow")
    assert not out.exists()


def _tiny_model(tmp_path, capsys):
    sq = tmp_path / "sq.txt"
    sq.write_text(SQUARE)
    model = tmp_path / "m.vbc"
    rc, _, err = run_cli(["fit", sq, "--steps", "2", "-o", model, "--quiet"], capsys)
    assert rc == 0, err
    return model


def test_plot_simplices_seed_is_checked(tmp_path, capsys):
    out = tmp_path / "s.png"
    _expect(["plot", "simplices", CAGE, "--seed", "-1", "-o", out], capsys, "seed must be an integer")
    assert not out.exists()


def test_decimation_budget_is_checked():
    from vbc.viz.render import decimate

    with pytest.raises(VBCError, match="--max-faces"):
        decimate(np.zeros((3, 3)), np.array([[0, 1, 2]]), -5)


def test_step_counts_have_a_ceiling(tmp_path, capsys):
    sq = tmp_path / "sq.txt"
    sq.write_text(SQUARE)
    _expect(["fit", sq, "--steps", "99999999999999999999", "-o", tmp_path / "m.vbc"], capsys, "--steps")


def test_empty_method_list_is_refused(tmp_path, capsys):
    _expect(["plot", "coords", "--coords", ",", "--cage", CAGE, "--vertices", "0", "-o", tmp_path / "c.png"], capsys,
            "names no method")


@pytest.mark.parametrize("fps", ["1e-300", "1e300", "nan"])
def test_export_frame_rate_is_bounded(tmp_path, capsys, fps):
    _expect(["export", "--coords", "mvc", "--cage", CAGE, MESH, "--keys", CAGE, CAGE, "--fps", fps,
             "-o", tmp_path / "e.glb"], capsys, "--fps")
    assert not (tmp_path / "e.glb").exists()


@pytest.mark.parametrize("rows, match", [
    ("300 0 0", "these span 0 .. 300"),   # beyond 0-255
    ("-1 0.5 0.5", "these span -1 .. 1"),  # below 0
    ("nan 0 0", "the values in v.txt contain NaN"),
])
def test_interpolate_colours_out_of_range_are_refused_not_clipped(tmp_path, capsys, rows, match):
    K = len(np.loadtxt(CAGE))
    vals = tmp_path / "v.txt"
    vals.write_text(rows + "\n" + "1 1 1\n" * (K - 1))
    out = tmp_path / "i.ply"
    _expect(["interpolate", "--coords", "mvc", "--cage", CAGE, MESH, "--values", vals, "-o", out], capsys, match)
    assert not out.exists()


def test_interpolate_colour_scale_follows_the_cage_values():
    from vbc.applications.interpolate import values_to_colors

    # interpolated values all <= 1 from cage colours in 0-255 are dark, not full [0, 1] colours
    C = values_to_colors(np.array([[0.5, 1.0, 0.25]]), vrange=(0.0, 255.0))
    np.testing.assert_allclose(C, [[0.5 / 255, 1 / 255, 0.25 / 255]])
    np.testing.assert_allclose(values_to_colors(np.array([[0.5, 1.0, 0.25]])), [[0.5, 1.0, 0.25]])


def test_animate_values_without_a_video_are_refused(tmp_path, capsys):
    out = tmp_path / "a.pc2"
    _expect(["animate", "--coords", "mvc", "--cage", CAGE, MESH, CAGE, "--from-rest", "--values", "random",
             "-o", out], capsys, "--values colours the rendered video")
    assert not out.exists()


def test_compare_names_its_own_flags(tmp_path, capsys):
    sq = tmp_path / "sq.txt"
    sq.write_text(SQUARE)
    _expect(["compare", sq, "--methods", "foo", "--no-figure"], capsys, "--methods foo: unknown coordinate method")
    _expect(["compare", sq, "--h", "0", "--no-figure"], capsys, "--h 0.0: out of range")
    _expect(["compare", sq, "--ref-h", "0", "--no-figure"], capsys, "--ref-h 0.0: out of range")
    _expect(["coords", "harmonic", sq, _points(tmp_path), "--h", "nan", "-o", tmp_path / "w.npy"], capsys,
            "--h nan: out of range")
    # finer than a workstation can mesh: 2D from 5e-4, 3D from 0.01 (it used to run out of memory)
    _expect(["compare", sq, "--methods", "mvc", "--ref-h", "1e-4", "--no-figure"], capsys,
            "--ref-h 0.0001: out of range; give an edge length in [0.0005, 1]")
    _expect(["coords", "harmonic", bundled("3d/sphere_cage.obj"), _points(tmp_path, 3), "--h", "0.005", "-o",
             tmp_path / "w.npy"], capsys, "--h 0.005: out of range; give an edge length in [0.01, 1]")


def test_plot_coords_names_without_a_cage_ask_for_the_cage(tmp_path, capsys):
    _expect(["plot", "coords", "--coords", "mvc", "--vertices", "0", "-o", tmp_path / "c.png"], capsys,
            "--coords mvc: needs the cage; add --cage CAGE")


@pytest.mark.parametrize("height", ["0.0001", "0.0009"])
def test_fit_on_a_cage_too_thin_for_its_samples_is_one_line(tmp_path, capsys, height):
    sliver = tmp_path / "sliver.txt"
    sliver.write_text(f"0 0\n1 0\n1 {height}\n0 {height}\n")
    out = tmp_path / "m.vbc"
    _expect(["fit", sliver, "--steps", "2", "-o", out], capsys, "too thin or degenerate, thicken the cage")
    assert not out.exists()


def test_fit_that_diverges_from_the_start_writes_nothing(tmp_path, capsys):
    out = tmp_path / "m.vbc"
    _expect(["fit", CAGE, "--steps", "5", "--lr", "1e30", "-o", out], capsys, "training diverged")
    assert not out.exists()


@pytest.mark.parametrize("argv, match", [
    (["fit", CAGE, "--seed", "abc", "-o", "m.vbc"], "vbc: error: fit: argument --seed: invalid int value"),
    (["fit", CAGE, "--energy", "arap", "-o", "m.vbc"], "vbc: error: fit: argument --energy: invalid choice"),
    (["eval", "m.vbc"], "vbc: error: eval: the following arguments are required"),
    (["nope"], "vbc: error: argument COMMAND: invalid choice: 'nope'"),
])
def test_usage_errors_are_one_line_too(tmp_path, capsys, monkeypatch, argv, match):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        run_cli(argv, capsys)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and match in error_line(err) and "--help" in err, err


@pytest.mark.parametrize("flag", [["--domain", "hull"], ["--strict"]])
def test_cage_flags_on_a_command_that_reads_no_cage_are_refused(tmp_path, capsys, flag):
    _expect(["eval", "m.vbc", _points(tmp_path), "-o", tmp_path / "w.npy", *flag], capsys,
            "set how a cage file is read, and this command reads none")
    assert not (tmp_path / "w.npy").exists()


def test_sizes_beyond_the_machine_are_refused_up_front(tmp_path, capsys):
    """Sizes that used to run out of memory or time (a 100,000-pixel video, 10^8 frames, a 20,000-pixel
    heat map, and what a GIF or USD file keeps until written) are refused before any work, naming the flag."""
    bishop = [bundled(f"3d/bishop_{s}.obj") for s in ("cage", "mesh", "cage_deformed")]
    src = ["--coords", "mvc", "--cage", bishop[0], bishop[1], bishop[2], "--from-rest"]
    _expect(["animate", *src, "--size", "100000", "-o", tmp_path / "a.gif"], capsys,
            "--size 100000: give 16 to 4096 pixels")
    _expect(["animate", *src, "--frames", "20000", "--size", "1024", "-o", tmp_path / "a.gif"], capsys,
            "the GIF's frames, kept until written, would take 19.5 GiB")
    if importlib.util.find_spec("pxr"):  # usd-core keeps every time sample; PC2 and frame folders stream
        _expect(["animate", *src, "--frames", "100000", "-o", tmp_path / "a.usdc"], capsys,
                "--frames 100000: the USD time samples in float32 (8,157 vertices each) would take 9.1 GiB; "
                "use at most")
    _expect(["animate", *src, "--frames", "100000000", "--frames-dir", tmp_path / "fr"], capsys, "--frames")
    _expect(["export", "--coords", "mvc", "--cage", bishop[0], bishop[1], "--keys", bishop[2], "--from-rest",
             "--frames", "100000000", "--negative", "clamp", "-o", tmp_path / "a.glb"], capsys,
            "must be an integer in 2..100,000")
    _expect(["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--vertices", "0", "--resolution", "20000",
             "-o", tmp_path / "c.png"], capsys, "resolution must be an integer in 2..4,096")
    assert not any(tmp_path.iterdir())


def test_out_of_memory_names_only_this_commands_size_flags(tmp_path, capsys, monkeypatch):
    import vbc.registry

    def too_big(*a, **k):
        raise MemoryError("Unable to allocate 93.1 GiB for an array with shape (100000, 125000)")

    monkeypatch.setattr(vbc.registry, "build_method", too_big)
    rc, _, err = run_cli(["coords", "harmonic", CAGE, _points(tmp_path), "--h", "0.01", "-o", tmp_path / "w.npy"],
                         capsys)
    line = error_line(err)
    assert rc == 2 and line.startswith("vbc: error: out of memory (Unable to allocate 93.1 GiB")
    assert line.endswith("use a smaller cage (decimate it) or mesh, or lower --h") and "--batch" not in line


def test_a_failed_torch_allocation_is_one_line_out_of_memory_and_other_runtime_errors_are_not(
        tmp_path, capsys, monkeypatch):
    import vbc.registry

    def too_big(*a, **k):  # the message torch's CPU allocator raises (a RuntimeError, not MemoryError)
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:118] data. DefaultCPUAllocator: can't allocate memory: "
                           "you tried to allocate 8053063680 bytes. Error code 12 (Cannot allocate memory)")

    monkeypatch.setattr(vbc.registry, "build_method", too_big)
    args = ["coords", "harmonic", CAGE, _points(tmp_path), "--h", "0.01", "-o", tmp_path / "w.npy"]
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and error_line(err).startswith("vbc: error: out of memory (tried to allocate 7.5 GiB); ")

    def cuda_too_big(*a, **k):
        raise RuntimeError("CUDA out of memory. Tried to allocate 2.00 GiB (GPU 0; 79.1 GiB total capacity)")

    monkeypatch.setattr(vbc.registry, "build_method", cuda_too_big)
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and error_line(err).startswith("vbc: error: out of memory (tried to allocate 2.00 GiB); ")

    def a_bug(*a, **k):
        raise RuntimeError("mat1 and mat2 shapes cannot be multiplied")

    monkeypatch.setattr(vbc.registry, "build_method", a_bug)
    with pytest.raises(RuntimeError, match="shapes"):  # not dressed up as a user error
        run_cli(args, capsys)
    assert not (tmp_path / "w.npy").exists()


def test_ctrl_c_inside_a_numba_kernel_is_an_interruption_not_a_traceback(tmp_path, capsys, monkeypatch):
    import vbc.registry

    def interrupted_kernel(*a, **k):  # what numba's dispatcher raises when Ctrl-C arrives during a call
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as e:
            raise SystemError("CPUDispatcher(<function _containing>) returned a result with an exception set") from e

    monkeypatch.setattr(vbc.registry, "build_method", interrupted_kernel)
    args = ["coords", "harmonic", CAGE, _points(tmp_path), "--h", "0.01", "-o", tmp_path / "w.npy"]
    rc, _, err = run_cli(args, capsys)
    assert rc == 130 and err.strip().endswith("vbc: interrupted") and "Traceback" not in err
    assert not (tmp_path / "w.npy").exists()

    def other(*a, **k):
        raise SystemError("a real bug")

    monkeypatch.setattr(vbc.registry, "build_method", other)
    with pytest.raises(SystemError, match="a real bug"):
        run_cli(args, capsys)


def test_flags_that_would_do_nothing_are_refused(tmp_path, capsys):
    sq = tmp_path / "sq.txt"
    sq.write_text(SQUARE)
    png = tmp_path / "x.png"
    _expect(["plot", "simplices", CAGE, "--view", "10,10", "-o", png], capsys,
            "--view 10,10: sets the camera of 3D figures, and this cage is 2D")
    _expect(["plot", "coords", "--coords", "mvc", "--cage", CAGE, "--vertices", "0", "--view", "0,0", "-o", png],
            capsys, "this cage is 2D")
    _expect(["simplices", sq, "--view", "0,0"], capsys, "--view 0,0: sets the camera of the --plot figure")
    _expect(["compare", sq, "--methods", "mvc", "--figure", png, "--no-figure"], capsys,
            "--figure shapes the figure that --no-figure leaves out")
    _expect(["compare", sq, "--methods", "mvc", "--vertices", "0", "--no-figure"], capsys,
            "--vertices shapes the figure")
    _expect(["compare", sq, "--methods", "mvc", "--h", "0.1", "--no-figure"], capsys,
            "--h sets the interior mesh of harmonic and lbc, and none of --methods mvc has one")
    _expect(["coords", "mvc", sq, _points(tmp_path), "--h", "0.1", "-o", tmp_path / "w.npy"], capsys,
            "--h sets the interior mesh of harmonic and lbc, and mvc has none")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.txt", "sq.txt"]


def test_plot_simplices_takes_a_3d_view(tmp_path, capsys):
    from PIL import Image

    outs = []
    for view in (["--view=-35,20"], ["--view", "90,0"], ["--view", "-35,20"]):  # a negative azimuth alone too
        out = tmp_path / f"s{len(outs)}.png"
        rc, _, err = run_cli(["plot", "simplices", bundled("3d/sphere_cage.obj"), *view, "-o", out, "-q"], capsys)
        assert rc == 0, err
        outs.append(np.asarray(Image.open(out)))
    assert outs[0].shape == outs[1].shape and (outs[0] != outs[1]).any()  # the camera moved
    assert (outs[0] == outs[2]).all()


def test_bad_vertices_and_pipe_outputs_are_refused_before_any_method_is_built(tmp_path, capsys, monkeypatch):
    import vbc.registry

    def never(*a, **k):
        raise AssertionError("a method was built before the arguments were checked")

    monkeypatch.setattr(vbc.registry, "build_method", never)
    _expect(["compare", CAGE, "--methods", "mvc", "--vertices", "0,25", "--figure", tmp_path / "c.png"], capsys,
            "--vertices: indices must be in 0..19")
    fifo = tmp_path / "w.npy"
    os.mkfifo(fifo)
    _expect(["coords", "mvc", CAGE, _points(tmp_path), "-o", fifo], capsys, "is not a regular file")


def test_a_file_after_an_option_gets_a_hint(tmp_path, capsys):
    rc, _, err = run_cli(["view", "m.vbc", "--quiet", "mesh.obj"], capsys)
    line = error_line(err)
    assert rc == 2 and "unrecognized arguments: mesh.obj" in line
    assert "give every file before the options" in line and "see 'vbc view --help'" in line


@pytest.mark.parametrize("argv, line", [
    (["compare", "c.txt", "--view", "1,1"], "vbc: error: compare: no option --view; see 'vbc compare --help'"),
    (["eval", "m.vbc", "p.npy", "-o", "x.npy", "--steps", "5"], "vbc: error: eval: no option --steps; see 'vbc eval --help'"),
    (["plot", "coords", "m.vbc", "--vertices", "0", "-o", "a.png", "--fps=3"], "vbc: error: plot coords: no option --fps; see 'vbc plot coords --help'"),
    (["batch", "j.toml", "-o", "o", "--strict"], "vbc: error: batch: no option --strict; see 'vbc batch --help'"),
    ([], "vbc: error: give a command; see 'vbc --help'"),
    (["--foo"], "vbc: error: no option --foo; see 'vbc --help'"),
    (["plot"], "vbc: error: give a figure; see 'vbc plot --help'"),
])
def test_an_unknown_option_or_no_command_is_one_line_naming_the_command(capsys, argv, line):
    """The top parser answered for its sub-commands ('vbc --help', a hint about file order), and
    no command printed the 27-line usage."""
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and err == line + "\n" and not out


def test_json_output_is_strict_json_with_non_finite_numbers_as_null(capsys):
    """A diverged run's energy was written as a bare Infinity, which strict JSON readers refuse."""
    import json

    import numpy as np

    from vbc.cli.common import emit_json

    emit_json({"a": float("inf"), "b": [np.float32("nan"), 1.5], "c": {"d": -np.inf}, "e": np.arange(2)})
    out = capsys.readouterr().out

    def refuse(name):
        raise ValueError(name)

    assert json.loads(out, parse_constant=refuse) == {"a": None, "b": [None, 1.5], "c": {"d": None}, "e": [0, 1]}


def test_an_output_that_is_one_of_the_inputs_is_refused_and_the_input_kept(tmp_path, capsys):
    """vbc deform ... -o MESH replaced the rest mesh, vbc eval ... -o POINTS the points (exit 0)."""
    import shutil

    mesh, cage = tmp_path / "m.obj", bundled("3d/sphere_cage.obj")
    shutil.copy(bundled("3d/sphere_mesh.obj"), mesh)
    before = mesh.read_bytes()
    rc, _, err = run_cli(["deform", "--coords", "mvc", "--cage", cage, mesh, bundled("3d/sphere_cage_deformed.obj"),
                          "-o", mesh], capsys)
    assert rc == 2 and error_line(err) == (f"vbc: error: {mesh}: is also an input of this command; write the "
                                           "output to another file, so that the input stays whole")
    assert mesh.read_bytes() == before
    pts = tmp_path / "p.npy"
    np.save(pts, np.zeros((2, 3)))
    link = tmp_path / "link.npy"
    link.symlink_to(pts)  # the same file by another name
    rc, _, err = run_cli(["coords", "mvc", cage, pts, "-o", link], capsys)
    assert rc == 2 and "is also an input" in error_line(err) and np.load(pts).shape == (2, 3)
