"""The memory a process may use: a container's cgroup limit (versions 1 and 2) counts, not only
the machine's free memory, so a refusal comes in one line before the kernel's kill."""
import re

import pytest

from vbc import resources
from vbc.errors import VBCError

GiB = 1 << 30


def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_a_version_2_limit_is_limit_less_usage_plus_inactive_cache(tmp_path):
    root, proc = tmp_path / "cgroup", tmp_path / "proc"
    _write(proc, "0::/job/step\n")
    _write(root / "job" / "step" / "memory.max", "max\n")  # no limit of its own
    _write(root / "job" / "step" / "memory.current", "123\n")
    _write(root / "job" / "memory.max", f"{2 * GiB}\n")
    _write(root / "job" / "memory.current", f"{GiB // 2}\n")
    _write(root / "job" / "memory.stat", "anon 1\ninactive_file 4096\nactive_file 7\n")
    _write(root / "memory.max", f"{8 * GiB}\n")
    _write(root / "memory.current", f"{GiB}\n")
    assert resources.cgroup_available(str(root), str(proc)) == 2 * GiB - GiB // 2 + 4096
    # inside a container the group's own path is not mounted: the mounted root's files count
    _write(proc, "0::/elsewhere/deep\n")
    assert resources.cgroup_available(str(root), str(proc)) == 7 * GiB


def test_a_version_1_limit_and_no_limit(tmp_path):
    root, proc = tmp_path / "cgroup", tmp_path / "proc"
    _write(proc, "12:pids:/\n4:memory:/process_api/abc\n3:cpu,cpuacct:/\n")
    mem = root / "memory"
    _write(mem / "memory.limit_in_bytes", "9223372036854771712\n")  # version 1's "no limit"
    _write(mem / "memory.usage_in_bytes", f"{GiB}\n")
    assert resources.cgroup_available(str(root), str(proc)) is None
    _write(mem / "memory.limit_in_bytes", f"{3 * GiB}\n")
    _write(mem / "memory.stat", "cache 10\ninactive_file 99\ntotal_inactive_file 8192\n")
    assert resources.cgroup_available(str(root), str(proc)) == 2 * GiB + 8192
    _write(mem / "memory.usage_in_bytes", f"{3 * GiB}\n")  # at the limit: the droppable cache
    assert resources.cgroup_available(str(root), str(proc)) == 8192
    assert resources.cgroup_available(str(root), str(tmp_path / "missing")) is None


def test_available_memory_is_the_least_of_the_machine_and_the_cgroup(monkeypatch):
    monkeypatch.setattr(resources, "machine_available", lambda: 16 * GiB)
    monkeypatch.setattr(resources, "cgroup_available", lambda: 3 * GiB)
    assert resources.available_memory() == 3 * GiB
    monkeypatch.setattr(resources, "cgroup_available", lambda: None)
    assert resources.available_memory() == 16 * GiB
    monkeypatch.setattr(resources, "machine_available", lambda: None)
    assert resources.available_memory() is None


def test_the_simplex_search_and_the_pair_memo_heed_a_container_limit(monkeypatch):
    from vbc.simplices.search import check_memory, memory_needed
    from vbc.training.samples import PAIR_MEMO_BYTES, memo_budget

    need = memory_needed(2_000, 3)
    check_memory(2_000, 3)  # this machine has room
    monkeypatch.setattr(resources, "cgroup_available", lambda: need)
    with pytest.raises(VBCError, match=r"needs about 1\.\d GiB for its simplex search and 1\.\d GiB are "
                                       r"free to this process; decimate"):
        check_memory(2_000, 3)
    assert memo_budget("cpu") == need // 4 < PAIR_MEMO_BYTES
    assert memo_budget("cuda") == PAIR_MEMO_BYTES  # a CUDA fit keeps its memo on the GPU
    monkeypatch.setattr(resources, "cgroup_available", lambda: None)
    assert memo_budget("cpu") == min(PAIR_MEMO_BYTES, resources.machine_available() // 4)


def test_an_animation_is_held_to_half_of_what_a_container_leaves(monkeypatch):
    from vbc.applications.animate import MAX_FRAMES_BYTES, check_frames_memory, frames_budget

    monkeypatch.setattr(resources, "cgroup_available", lambda: GiB // 2)
    assert frames_budget() == GiB // 4 < MAX_FRAMES_BYTES
    check_frames_memory(1_000, 8_157, 3)  # 0.18 GiB
    with pytest.raises(VBCError, match=r"--frames 2000: the deformed meshes \(8,157 vertices each\) would take "
                                       r"0.4 GiB \(of the 0.25 GiB allowed: half the memory free to this "
                                       r"process\); use at most 1,371 frames"):
        check_frames_memory(2_000, 8_157, 3)
    with pytest.raises(VBCError, match=r"use at most 2,742 frames"):  # float32, as USD keeps time samples
        check_frames_memory(4_000, 8_157, 3, itemsize=4)


def test_an_animation_streams_where_it_can_and_is_sized_where_it_cannot(tmp_path, capsys, monkeypatch):
    """PC2 and --frames-dir read the deformed meshes one at a time, so an animation whose meshes
    would not fit the budget is written; USD (usd-core keeps the samples) and GIF (Pillow keeps the
    frames) are refused in one line before binding, naming the frame count that fits."""
    from vbc.demo import bundled
    from vbc.geometry import read_mesh

    from .conftest import error_line, run_cli

    monkeypatch.setattr(resources, "cgroup_available", lambda: 2 << 20)  # budget 1 MiB
    sphere = [bundled(f"3d/sphere_{s}.obj") for s in ("cage", "mesh", "cage_deformed")]
    head = ["animate", "--coords", "mvc", "--cage", sphere[0], sphere[1], sphere[2], "--from-rest"]
    n = len(read_mesh(sphere[1]).V)
    assert 100 * n * 3 * 8 > 1 << 20  # the float64 meshes of 100 frames exceed the budget
    rc, _, err = run_cli([*head, "--frames", "100", "-o", tmp_path / "a.pc2", "--frames-dir", tmp_path / "fr"],
                         capsys)
    assert rc == 0, err
    assert (tmp_path / "a.pc2").stat().st_size == 32 + 100 * n * 12 and len(list((tmp_path / "fr").iterdir())) == 100
    for out, match in (("b.usda", r"--frames 200: the USD time samples .* use at most 136 frames"),
                       ("c.gif", r"--frames 200 --size 480: the GIF's frames, kept until written, would take")):
        if out.endswith(".usda"):
            pytest.importorskip("pxr")
        rc, _, err = run_cli([*head, "--frames", "200", "-o", tmp_path / out], capsys)
        assert rc == 2 and re.search(match, error_line(err)), err
        assert not (tmp_path / out).exists()
