"""vbc.progress: a job shows nothing in its first seconds, then every phase at once."""
import sys
import time

from vbc.progress import Progress


def test_a_job_shows_nothing_in_its_quiet_window(capsys):
    p = Progress(after=60.0)
    with p.phase("set-up"):
        time.sleep(0.05)
    bar = p(total=10, desc="points")
    bar.update(10)
    bar.close()
    assert capsys.readouterr().err == ""


def test_after_the_quiet_window_every_phase_shows_at_once(capsys):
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
    p = Progress(enabled=False, after=0.0)
    with p.phase("set-up"):
        pass
    bar = p(total=2, desc="x")
    bar.update(2)
    bar.close()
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
