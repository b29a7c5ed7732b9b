"""Ray stays out of a command's output and does not outlive its driver (sonarsim.dataset._ray, which both
``sonarsim dataset`` and ``planning evaluate`` connect through). Ray itself is replaced by a stand-in
that records its shutdown, so these run in a fraction of a second."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

FAKE_RAY = """
import sys
from pathlib import Path
marker = Path(sys.argv[1])
class FakeRay:
    up = True
    def is_initialized(self):
        return self.up
    def shutdown(self):
        print("ray: shutting down")  # Ray prints; it must land on stderr
        marker.write_text("shut down")
        self.up = False
ray = FakeRay()
"""


def _run(body: str, marker: Path) -> subprocess.CompletedProcess:
    code = FAKE_RAY + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code, str(marker)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_native_and_python_stdout_go_to_stderr(tmp_path):
    """Inside stdout_to_stderr, writes to file descriptor 1 (native code) and print() reach stderr;
    stdout carries only what the command prints afterwards."""
    done = _run("""
        import os
        from sonarsim.dataset._ray import stdout_to_stderr
        with stdout_to_stderr():
            os.write(1, b"native warning\\n")
            print("python warning")
        print("summary")
    """, tmp_path / "unused")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "summary\n"
    assert "native warning" in done.stderr and "python warning" in done.stderr


def test_sigterm_shuts_the_local_cluster_down_first(tmp_path):
    """A driver stopped by SIGTERM shuts its cluster down, then ends with SIGTERM's status; what
    Ray prints on the way goes to stderr."""
    marker = tmp_path / "marker"
    done = _run("""
        import os, signal, time
        from sonarsim.dataset._ray import shutdown_with_driver
        shutdown_with_driver(ray)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)
        print("not reached")
    """, marker)
    assert done.returncode == -signal.SIGTERM
    assert marker.read_text() == "shut down"
    assert done.stdout == "" and "ray: shutting down" in done.stderr


def test_normal_exit_shuts_the_local_cluster_down(tmp_path):
    """A driver that ends normally (or on an exception) shuts its cluster down at exit."""
    marker = tmp_path / "marker"
    done = _run("""
        from sonarsim.dataset._ray import shutdown_with_driver
        shutdown_with_driver(ray)
        raise SystemExit(3)
    """, marker)
    assert done.returncode == 3 and marker.read_text() == "shut down"
