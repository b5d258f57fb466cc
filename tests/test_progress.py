"""One rule for ``PRBENCH_NO_PROGRESS``, shared by every loop that shows a bar."""

import pytest

from prbench.progress import progress_bar, progress_enabled


@pytest.mark.parametrize("value, shown", [(None, True), ("", True), ("0", True), (" 0 ", True),
                                          ("1", False), ("true", False), ("yes", False), ("no", False)])
def test_the_variable_set_to_anything_but_empty_or_0_turns_bars_off(monkeypatch, value, shown):
    if value is None:
        monkeypatch.delenv("PRBENCH_NO_PROGRESS", raising=False)
    else:
        monkeypatch.setenv("PRBENCH_NO_PROGRESS", value)
    assert progress_enabled() is shown and progress_enabled(True) is shown
    assert progress_enabled(False) is False
    items = [1, 2, 3]
    bar = progress_bar(items, len(items), "test")
    assert (bar is items) is not shown and list(bar) == items


def test_only_progress_py_reads_the_variable_and_cli_py_sets_it():
    from pathlib import Path

    import prbench

    pkg = Path(prbench.__file__).resolve().parent
    named = {f.relative_to(pkg).as_posix() for f in pkg.rglob("*.py") if "PRBENCH_NO_PROGRESS" in f.read_text()}
    assert named == {"progress.py", "cli.py"}


def test_a_message_while_a_bar_is_drawn_gets_a_line_of_its_own(capsys):
    """Issue 24: the signal handler's warning was glued onto the progress bar's line. prbench's
    log handler writes through tqdm while a bar is live: the bar is cleared, the message printed on
    its own line, the bar redrawn."""
    import logging
    import re
    import sys

    from tqdm import tqdm

    from prbench.cli import restore_logging, setup_logging

    saved = setup_logging(0, False)
    try:
        bar = tqdm(total=10, file=sys.stderr, desc="train pn_vlad", mininterval=0)
        bar.update(3)
        logging.getLogger("prbench").warning("SIGINT: finishing this step and saving a checkpoint")
        bar.update(1)
        bar.close()
    finally:
        restore_logging(saved)
    err = capsys.readouterr().err
    assert "train pn_vlad" in err
    assert "SIGINT: finishing this step and saving a checkpoint" in re.split(r"[\r\n]", err), err
