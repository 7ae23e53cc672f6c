"""The one progress bar: on stderr when asked for, nothing at all otherwise."""

from eventpose.progress import progress_bar


def test_a_bar_counts_on_stderr_and_none_when_off(capsys):
    bar = progress_bar(4, unit="batch", desc="predict", leave=True)  # left on screen: its last state is read
    bar.update(3)
    bar.close()
    captured = capsys.readouterr()
    assert captured.out == "" and "predict" in captured.err and "3/4" in captured.err
    assert progress_bar(4, unit="batch", enabled=False) is None


def test_bytes_scale_by_1024(capsys):
    bar = progress_bar(2048, unit="B", unit_scale=True, desc="events.txt", leave=True)
    bar.update(2048)
    bar.close()
    assert "2.00k/2.00k" in capsys.readouterr().err  # 2048 / 1024, not 2.05k
