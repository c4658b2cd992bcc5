"""A worker killed mid-study: the CLI prints one line and exits 1 (issue 22)."""

import signal
import subprocess
import sys
import time

import pytest

psutil = pytest.importorskip("psutil")


@pytest.mark.parametrize("study", ["closed-loop", "uncertainty-scale"])
def test_a_killed_worker_ends_the_run_with_one_line(tmp_path, study):
    """Both parallel paths: simulation campaigns (closed-loop), shared campaigns (scale)."""
    run = subprocess.Popen(
        [sys.executable, "-m", "uccd", "reproduce", study, "--fast", "--workers", "2",
         "--quiet", "--json", str(tmp_path / "out.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    killed = False
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None and not killed:
        for child in psutil.Process(run.pid).children(recursive=True):
            try:
                if "resource_tracker" not in " ".join(child.cmdline()):
                    child.send_signal(signal.SIGKILL)  # an OOM kill, as the kernel does it
                    killed = True
                    break
            except psutil.Error:
                continue
        time.sleep(0.05)
    _out, err = run.communicate(timeout=300)
    if not killed:
        pytest.skip("the study finished before a worker could be killed")
    assert run.returncode == 1, err
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and "worker process died" in lines[0], err
    assert not (tmp_path / "out.json").exists()  # nothing half-written
