"""The command line: exit codes, one-line errors, JSON output, no half-written files."""
import json
import subprocess
import sys

import pytest

from vbc.demo import bundled

from .conftest import data_path, error_line, run_cli


def test_simplices_json_has_table2_fields(capsys):
    rc, out, _ = run_cli(["simplices", str(data_path("2d/woody_cage.txt")), "--json"], capsys)
    assert rc == 0
    d = json.loads(out)
    for k in ("dim", "cage_vertices", "possible", "interior", "used", "seconds"):
        assert k in d
    assert d["dim"] == 2 and d["cage_vertices"] == 26 and d["possible"] == 2600


def test_simplices_plot_writes_png(tmp_path, capsys):
    png = tmp_path / "s.png"
    rc, _, _ = run_cli(["simplices", str(bundled("2d/gingerbread_cage.txt")), "--plot", str(png), "-q"], capsys)
    assert rc == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content,msg", [
    ("1 2\nfoo\n", "cannot"),
    ("0 0\n1 1\n1 0\n0 1\n", "intersects itself"),
])
def test_bad_cage_exits_2_with_one_line(tmp_path, capsys, content, msg):
    p = tmp_path / "bad.txt"
    p.write_text(content)
    rc, out, err = run_cli(["simplices", str(p)], capsys)
    assert rc == 2 and msg in error_line(err)


def test_missing_file_exits_2(capsys):
    rc, _, err = run_cli(["simplices", "/nonexistent/cage.obj"], capsys)
    assert rc == 2 and "no such file" in err


def test_mesh_outside_cage_exits_2(tmp_path, capsys):
    p = tmp_path / "m.obj"
    p.write_text("v 1000 1000 0\nv 1001 1000 0\nv 1000 1001 0\nf 1 2 3\n")
    rc, _, err = run_cli(["simplices", str(data_path("2d/woody_cage.txt")), "--mesh", str(p)], capsys)
    assert rc == 2 and "outside" in err


def test_console_script_runs_as_module():
    r = subprocess.run([sys.executable, "-m", "vbc", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("vbc ")


def test_too_small_an_address_space_is_refused_in_one_line_before_the_imports(tmp_path, monkeypatch):
    """Under ``ulimit -v`` of about 1 GB torch, numba and OpenBLAS fail with an OpenBLAS message
    and exit 1, a hang or a traceback; the CLI refuses first (exit 2, one line, nothing written)."""
    import resource

    from vbc.cli import MIN_ADDRESS_SPACE, _address_space_refusal

    def limited():
        resource.setrlimit(resource.RLIMIT_AS, (2 ** 30, resource.getrlimit(resource.RLIMIT_AS)[1]))

    cage = data_path("2d/woody_cage.txt")
    r = subprocess.run([sys.executable, "-m", "vbc", "simplices", str(cage), "--plot", str(tmp_path / "s.png")],
                       capture_output=True, text=True, preexec_fn=limited, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and not list(tmp_path.iterdir())
    assert r.stderr.count("\n") == 1 and "ulimit -v 1048576" in r.stderr and "at least 1310720" in r.stderr
    monkeypatch.setattr(resource, "getrlimit", lambda which: (int(MIN_ADDRESS_SPACE), resource.RLIM_INFINITY))
    assert _address_space_refusal() is None
    monkeypatch.setattr(resource, "getrlimit", lambda which: (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    assert _address_space_refusal() is None
