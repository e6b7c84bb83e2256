"""The command line: summaries, and errors printed without a traceback."""

from jaximp.cli import main


def test_info_prints_summary(capsys):
    assert main(["info", "puma560"]) == 0
    out = capsys.readouterr().out
    assert "6 joints, 6 motors" in out and "condition number at home" in out
    assert "q2        hinge       -45.0     225.0       186.4 N m" in out


def test_info_reports_errors_without_traceback(capsys):
    assert main(["info", "no/such/arm.xml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaximp info: error: no arm model at") and "Traceback" not in err
