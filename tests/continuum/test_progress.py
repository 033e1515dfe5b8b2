"""Progress off a terminal is plain lines: no carriage returns that run into the next report."""

import io

from continuum.progress import progress_bar


def test_off_a_terminal_every_refresh_is_its_own_line():
    log = io.StringIO()
    bar = progress_bar(5, log_interval=0.0, stream=log, desc="work", unit="step")
    for _ in range(5):
        bar.update(1)
    bar.close()
    text = log.getvalue()
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert len(lines) >= 5 and all(line.startswith("work") for line in lines)
    assert "5/5" in lines[-1]


def test_a_forward_run_logs_plain_lines(tmp_path, capsys):
    from suspflow.cli import main

    scene = tmp_path / "s.toml"
    scene.write_text("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[sbm]\nstrain = 20.0\nn_strains = 3\n")
    assert main(["forward", str(scene), "-o", str(tmp_path / "o.h5")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "sbm" in err
