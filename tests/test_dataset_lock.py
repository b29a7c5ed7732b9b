"""One job per store: a second job on a store in use is refused naming the holder; the lock dies
with its holder, so a store whose job was killed with SIGKILL is resumed at once."""

import signal
import subprocess
import sys
import time

from sonarsim import SonarConfig
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import StoreLock
from sonarsim.dataset.layout import read_attrs
from sonarsim.world.scene import DIFFICULTIES

CONFIG = DatasetConfig(target_count=120, view_count=2, seed=8, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1),
                       scene=DIFFICULTIES["calibrated"].scene)  # the legacy model's preset
FLAGS = ["--targets", "120", "--views", "2", "--seed", "8", "--difficulty", "calibrated", "--rays-per-bin", "1", "--along-track-rays", "1",
         "--device", "cpu", "--no-progress", "--shard-targets", "4"]


def running_pid(out) -> int | None:
    """pid in the store's newest run record while that run is running."""
    try:
        run = read_attrs(out)["runs"][-1]
    except Exception:  # not created yet
        return None
    return run["pid"] if run.get("status") == "running" else None


def test_second_job_refused_and_lock_free_after_sigkill(tmp_path, capsys):
    """While a job renders, the same command is refused (exit 2, one line with the holder's pid,
    host and start time) and changes nothing; after SIGKILL of the holder the lock is free and the
    store is finished by the next run."""
    from sonarsim.cli import main

    out = tmp_path / "ds"
    job = subprocess.Popen([sys.executable, "-m", "sonarsim", "dataset", "--out", str(out), "--batch", "1", *FLAGS],
                           cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and job.poll() is None and running_pid(out) is None:
            time.sleep(0.01)
        assert running_pid(out) == job.pid, "the job did not start rendering"
        record = read_attrs(out)["runs"][-1]
        rc = main(["dataset", "--out", str(out), *FLAGS])
        lines = [line for line in capsys.readouterr().err.splitlines() if line.strip() and "CUDA driver" not in line]
        assert job.poll() is None, "the first job ended before the second was refused"
        assert rc == 2 and len(lines) == 1, lines
        assert lines[0].startswith(f"error: {out} is in use by another dataset job (pid {job.pid} on host ")
        assert record["date_utc"] in lines[0]
        assert not StoreLock(out).try_acquire()
    finally:
        job.send_signal(signal.SIGKILL)
        job.wait()
    lock = StoreLock(out)
    assert lock.try_acquire()  # the kernel released the killed job's lock
    lock.release()
    summary = generate_dataset(CONFIG, out, device="cpu", batch_targets=8)
    assert summary.complete and summary.rendered_targets + summary.reused_targets == CONFIG.target_count
