"""vbc.progress: a job shows nothing in its first seconds, then every phase at once."""
import sys
import time

from vbc.progress import Progress


def _run_a_job(p: Progress, steps: int = 3) -> None:
    """A phase, then a bar run to its end."""
    with p.phase("set-up"):
        time.sleep(0.05)
    bar = p(total=steps, desc="points")
    bar.update(steps)
    bar.close()


def test_a_job_shows_nothing_in_its_quiet_window(capsys):
    _run_a_job(Progress(after=60.0), 10)
    assert capsys.readouterr().err == ""


def test_after_the_quiet_window_every_phase_shows_at_once(capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    p = Progress(after=0.2)
    time.sleep(0.25)
    with p.phase("coverage set-up"):
        pass
    bar = p(total=3, desc="coverage")
    bar.update(3)
    bar.close()
    err = capsys.readouterr().err
    assert "coverage set-up" in err and "coverage:   0%" in err  # each shown when it opened


def test_a_disabled_job_shows_nothing(capsys):
    _run_a_job(Progress(enabled=False, after=0.0), 2)
    assert capsys.readouterr().err == ""


def test_the_clis_imports_show_a_status_line_on_a_terminal_only(capsys, monkeypatch):
    """vbc's own imports (seconds on a cold start) get the job's status line after its quiet
    window, on a terminal and without --quiet / --json; a log file gets nothing."""
    from vbc.cli import _loading_line

    for tty, argv, shown in ((True, ["fit", "c.txt"], True), (True, ["fit", "c.txt", "--json"], False),
                             (True, ["fit", "-q"], False), (False, ["fit", "c.txt"], False)):
        monkeypatch.setattr(sys.stderr, "isatty", lambda tty=tty: tty)
        with _loading_line(argv, after=0.05):
            time.sleep(0.4)
        err = capsys.readouterr().err
        assert ("vbc: loading torch" in err) == shown, (tty, argv, err)


def test_a_log_file_gets_no_status_line_or_bar_and_a_short_command_none_at_all(tmp_path, capsys, monkeypatch):
    """Status lines and bars are redrawn with carriage returns: a log (not a terminal) gets none,
    so a failed command's stderr is its one error line."""
    import numpy as np

    from .conftest import run_cli

    _run_a_job(Progress(after=0.0))
    assert capsys.readouterr().err == ""
    np.save(tmp_path / "p.npy", np.array([[0.5, 0.5], [5.0, 5.0]]))
    (tmp_path / "sq.txt").write_text("0 0\n1 0\n1 1\n0 1\n")
    for tty in (False, True):  # a short command shows nothing on a terminal either (its first 2 s)
        monkeypatch.setattr(sys.stderr, "isatty", lambda tty=tty: tty)
        rc, _, err = run_cli(["coords", "mvc", str(tmp_path / "sq.txt"), str(tmp_path / "p.npy"), "-o",
                              str(tmp_path / "w.npy")], capsys)
        assert rc == 2 and err.startswith("vbc: error: 1 of 2 points lie outside") and "\r" not in err
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)  # a fit's step bar: a terminal's only too
    rc, _, err = run_cli(["fit", str(tmp_path / "sq.txt"), "--steps", "5", "-o", str(tmp_path / "m.vbc")], capsys)
    assert rc == 0 and "\r" not in err and "it/s" not in err
