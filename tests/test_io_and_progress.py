"""Atomic output and progress lines (msmpc.io, msmpc.progress)."""

import io
import os

import pytest

import msmpc
import msmpc.io as mio
from msmpc.progress import Progress


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    mio.atomic_write_text(target, "first")
    mio.atomic_write_text(target, "second")
    assert target.read_text() == "second"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_interrupted_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("complete old version")
    with pytest.raises(KeyboardInterrupt):
        with mio.atomic_path(target) as tmp:
            tmp.write_text("half-writ")
            raise KeyboardInterrupt
    assert target.read_text() == "complete old version"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_atomic_savefig_writes_png(tmp_path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1])
    path = mio.atomic_savefig(fig, tmp_path / "f.png")
    plt.close(fig)
    assert path.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "make, directory, match",
    [
        (lambda p: "", False, "the path is empty"),
        (lambda p: p, False, "is a directory"),
        (lambda p: p / "file.txt" / "x.json", False, "cannot create directory"),
        (lambda p: p / "file.txt", True, "not a directory"),
        (lambda p: os.devnull, False, "not a regular file"),
    ],
)
def test_check_writable_errors(tmp_path, make, directory, match):
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(msmpc.OutputError, match=match):
        mio.check_writable(make(tmp_path), directory=directory)


def test_output_error_is_both_library_and_os_error():
    assert issubclass(msmpc.OutputError, msmpc.MSMPCError)
    assert issubclass(msmpc.OutputError, OSError)


def test_progress_is_rate_limited_and_always_ends():
    out = io.StringIO()
    bar = Progress(10_000, "[x]", every=3600.0, stream=out)
    bar.start()
    for _ in range(10_000):
        bar.update()
    lines = out.getvalue().splitlines()
    assert lines[0] == "[x] 10000 items"
    assert len(lines) == 3 and lines[-1].startswith("[x] 10000/10000")  # first, last


def test_progress_disabled_prints_nothing():
    out = io.StringIO()
    bar = Progress(3, "[x]", enabled=False, stream=out)
    bar.start()
    bar.update(3)
    bar.finish("done")
    assert out.getvalue() == "" and bar.lines == 0


def test_ordered_map_reports_progress_from_a_process_pool():
    from concurrent.futures import ProcessPoolExecutor

    from msmpc.executors import ordered_map

    out = io.StringIO()
    bar = Progress(6, "[p]", every=0.0, stream=out)
    with ProcessPoolExecutor(2) as ex:
        res = ordered_map(abs, [-1, 2, -3, 4, -5, 6], ex, progress=bar)
    assert res == [1, 2, 3, 4, 5, 6]  # order kept
    assert bar.done == 6 and "[p] 6/6" in out.getvalue()


def test_ordered_map_submits_the_costliest_items_first():
    from concurrent.futures import ThreadPoolExecutor

    from msmpc.executors import ordered_map, submission_order

    costs = [1.0, 5.0, 1.0, 3.0, 5.0]
    assert submission_order(costs, 5) == [1, 4, 3, 0, 2]  # equal costs in the items' order
    assert list(submission_order(None, 3)) == [0, 1, 2]
    started = []
    with ThreadPoolExecutor(1) as pool:  # one worker: the items run in submission order
        res = ordered_map(lambda i: started.append(i) or 10 * i, range(5), pool, costs=costs)
    assert res == [0, 10, 20, 30, 40] and started == [1, 4, 3, 0, 2]
    assert ordered_map(abs, [-1, -2], costs=[0.0, 9.0]) == [1, 2]  # in-process: in order
    for bad in ([1.0], [1.0, -1.0], [1.0, float("nan")], "ab", 3):
        with pytest.raises(msmpc.ValidationError, match="costs must be a sequence of 2"):
            ordered_map(abs, [-1, -2], ThreadPoolExecutor(1), costs=bad)


def test_progress_eta_follows_the_run_order():
    weights = [1.0, 1.0, 1.0, 1.0, 8.0]
    bars = [Progress(5, "[o]", enabled=False, weights=weights, workers=2, order=order)
            for order in (None, [4, 0, 1, 2, 3])]  # fmt: skip
    for bar in bars:
        for i in range(3):
            bar.update(item=i, seconds=1.0)
    # in index order item 3 runs (half done) and item 4 waits: 8 s to go; submitted
    # costliest first, item 4 runs (half done, 4 s) while item 3 takes the other worker
    assert bars[0].eta(3.0) == pytest.approx(8.0) and bars[1].eta(3.0) == pytest.approx(4.0)
    with pytest.raises(msmpc.ValidationError, match="permutation of range"):
        Progress(3, "[o]", order=[0, 0, 1])


def test_suppress_stdout_silences_file_descriptor_one(capfd):
    with mio.suppress_stdout():
        os.write(1, b"banner from C\n")
    print("ours")
    captured = capfd.readouterr()
    assert "banner" not in captured.out and "ours" in captured.out


def test_ordered_map_keeps_finished_results_on_ctrl_c_when_asked():
    from msmpc.executors import ordered_map

    def fn(i):
        if i == 2:
            raise KeyboardInterrupt
        return 10 * i

    assert ordered_map(fn, range(4), keep_finished=True) == [0, 10, None, None]
    with pytest.raises(KeyboardInterrupt):
        ordered_map(fn, range(4))
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        assert ordered_map(lambda i: i * i, range(5), pool) == [0, 1, 4, 9, 16]


def test_remaining_seconds_list_schedules_the_pending_items():
    from msmpc.progress import remaining_seconds

    assert remaining_seconds(1.0, [1, 1, 1, 1], 2, 0) == 2.0  # two per worker
    assert remaining_seconds(1.0, [4, 1, 1], 2, 0) == 4.0  # the longest item bounds it
    assert remaining_seconds(2.0, [1, 1], 2, 2) == 1.0  # both running, counted half done
    assert remaining_seconds(1.0, [3, 1, 1, 1], 1, 1) == 4.5  # serial: the sum


def test_progress_eta_uses_weights_and_the_items_own_seconds():
    out = io.StringIO()
    weights = [1, 1] + [6] * 4
    bar = Progress(6, "[w]", every=0.0, stream=out, weights=weights, workers=2)
    bar.update(item=0, seconds=8.0)
    assert bar.eta(8.0) is None  # fewer than workers + 1 items: no ETA yet
    bar.update(item=1, seconds=8.0)
    bar.update(item=2, seconds=48.0)  # 8 s per unit of weight
    # pending weights 6, 6, 6: the other worker's running (half done), then two whole
    assert bar.eta(60.0) == 72.0  # loads 24 + 48 and 48
    line = out.getvalue().splitlines()[-1]
    assert line.startswith("[w] 3/6") and "ETA 72 s" in line


def test_progress_without_seconds_uses_the_wall_clock_and_checks_its_input():
    bar = Progress(4, "[c]", enabled=False, workers=1)
    bar.update(2)
    assert bar.eta(10.0) == 10.0  # 5 s per item, 2 to go, serially
    with pytest.raises(msmpc.ValidationError, match="weights"):
        Progress(3, "[c]", weights=[1, 2])
    with pytest.raises(msmpc.ValidationError, match="weights"):
        Progress(2, "[c]", weights=[1, float("nan")])
    with pytest.raises(msmpc.ValidationError, match="workers"):
        Progress(2, "[c]", workers=0)
    with pytest.raises(msmpc.ValidationError, match="n must be 1"):
        bar.update(2, item=3)


def test_ordered_map_eta_from_a_pool_is_near_the_real_remaining_time():
    """Equal items on two processes: every printed ETA within 0.6-1.6x of what followed."""
    import time
    from concurrent.futures import ProcessPoolExecutor

    from msmpc.executors import ordered_map

    bar = Progress(10, "[p]", enabled=False, workers=2)
    seen = []
    real_update = bar.update

    def spy(*args, **kwargs):
        real_update(*args, **kwargs)
        seen.append((time.perf_counter(), bar.eta()))

    bar.update = spy
    with ProcessPoolExecutor(2) as ex:
        ordered_map(time.sleep, [0.4] * 10, ex, progress=bar)
    end = seen[-1][0]
    checked = [(eta, end - t) for t, eta in seen if eta is not None]
    assert len(checked) >= 3 and bar._busy == pytest.approx(4.0, rel=0.25)
    for eta, actual in checked:
        if actual > 0.3:  # the last items: both a few rounding milliseconds
            assert 0.6 * actual <= eta <= 1.6 * actual, (eta, actual)
