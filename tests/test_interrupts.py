"""Ctrl-C at any moment: each CLI exits 130 with one ``error: interrupted`` line and no traceback,
whether the interrupt lands in the start-up imports, in a library that swallows it, or in the work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sonarsim.core.shipped import assets_dir

ROOT = Path(__file__).resolve().parent.parent
ASSETS = assets_dir()


SWATH = ["swath", "--line", "50", "0", "50", "600", "--region", "0", "0", "100", "600", "--targets", "2",
         "--device", "cpu", "--no-progress"]
"""A survey line of several seconds' work, with targets (trimesh builds their meshes): 4,500 pings,
about 7 s on a fast 2-core CPU (a 100 m line ended before the 2.5 s interrupt there)."""


def _commands(tmp: Path) -> dict[str, list[str]]:
    """One job of each CLI that runs for well over the longest delay tried."""
    return {
        "sonarsim": ["-m", "sonarsim", *SWATH, "--out", str(tmp / "survey.zarr")],
        "learn": ["-m", "learn", "evaluate-policy", "--policy", str(ASSETS / "policies" / "vqf-gmvatr-avg.pt"),
                  "--features", str(ASSETS / "features" / "gmvatr-avg.test-features.npz"), "--baselines",
                  "--json", str(tmp / "policy.json"), "--no-progress"],
        "planning": ["-m", "planning", "evaluate", "--seeds", "1", "--surveys", "1000", "--methods",
                     "sv-or+exh,single-pass", "--no-plots", "--no-progress", "--out", str(tmp / "results")],
    }


def _interrupt(argv: list[str], delay_s: float) -> tuple[int, list[str], float]:
    """Run ``python argv`` (this checkout's packages first), send SIGINT after ``delay_s``; (status,
    stderr lines, seconds to exit)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    job = subprocess.Popen([sys.executable, *argv], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True, env=env)
    time.sleep(delay_s)
    # The job must still be running when the signal goes: one that ended first says nothing about
    # Ctrl-C (and one caught in the interpreter's shutdown dies of the signal, status -2).
    assert job.poll() is None, f"{argv[:3]} ended within {delay_s} s: give the test a longer job"
    sent = time.monotonic()
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=120)
    lines = [line for line in err.splitlines() if line.strip() and "CUDA driver" not in line]
    return job.returncode, lines, time.monotonic() - sent


@pytest.mark.parametrize("delay_s", [0.3, 1.0, 2.5], ids=["imports", "trimesh-and-warp", "work"])
@pytest.mark.parametrize("cli", ["sonarsim", "learn", "planning"])
def test_ctrl_c_at_any_moment_exits_130_with_one_line(cli, delay_s, tmp_path):
    """SIGINT after 0.3 s (the package's own imports), 1 s (Warp, torch, trimesh, whose ``except
    BaseException`` swallowed it) and 2.5 s (the work): status 130, stderr one line, no traceback,
    and no output (nor staging) written."""
    status, lines, _ = _interrupt(_commands(tmp_path)[cli], delay_s)
    assert status == 130, (status, lines[-5:])
    assert lines == ["error: interrupted"], lines[-5:]
    assert sorted(tmp_path.rglob("*")) == []


def test_the_console_script_exits_130_too(tmp_path):
    """The ``sonarsim`` console script (its entry point, run as a file named ``sonarsim``), Ctrl-C
    during its imports and during the work: 130 and one line."""
    script = tmp_path / "bin" / "sonarsim"
    script.parent.mkdir()
    script.write_text("import sys\nfrom sonarsim.cli import console_main\nsys.exit(console_main())\n")
    for delay_s in (0.3, 2.5):
        status, lines, _ = _interrupt([str(script), *SWATH, "--out", str(tmp_path / "survey.zarr")], delay_s)
        assert (status, lines) == (130, ["error: interrupted"]), (delay_s, status, lines[-5:])
    assert [p.name for p in tmp_path.iterdir()] == ["bin"]


SWALLOWER = textwrap.dedent("""
    import time
    from sonarsim.core.interrupt import begin_work, run_main

    def main():
        begin_work()  # as sonarsim.core.errors.run_command does once the CLI is imported and parsed
        print("ready", flush=True)
        try:  # as trimesh does around its optional imports: the interrupt is swallowed
            time.sleep(1.5)
        except BaseException:
            pass
        end = time.monotonic() + 20  # then the work, which nothing would stop
        while time.monotonic() < end:
            time.sleep(0.01)
        return 0

    run_main(main)
""")


def test_a_swallowed_interrupt_is_raised_again():
    """The next library that catches ``BaseException``: a job that swallows every KeyboardInterrupt
    still ends within a few seconds of one Ctrl-C, with status 130 and one line."""
    job = subprocess.Popen([sys.executable, "-c", SWALLOWER], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    assert job.stdout.readline().strip() == "ready"
    sent = time.monotonic()
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=30)
    assert job.returncode == 130 and err.splitlines() == ["error: interrupted"], (job.returncode, err[-500:])
    assert time.monotonic() - sent < 10  # not the 20 s the job would run


ABANDONER = textwrap.dedent("""
    import os, signal, time
    from sonarsim.core.interrupt import begin_work, run_main

    async def write():
        pass

    def main():
        begin_work()
        pending = [write()]  # made, never handed to a loop: as zarr's sync() when a Ctrl-C lands in it
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
        return 0

    run_main(main)
""")


def test_a_coroutine_the_interrupt_abandoned_is_not_reported():
    """A Ctrl-C between a library making a coroutine and awaiting it: status 130 and the one line,
    not Python's 'coroutine ... was never awaited' warning when it is collected at exit."""
    job = subprocess.run([sys.executable, "-c", ABANDONER], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert job.returncode == 130 and job.stderr.splitlines() == ["error: interrupted"], (job.returncode, job.stderr)


IMPORTER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[1])
    from sonarsim.core.interrupt import install

    install()
    try:
        import self_interrupting  # sends itself SIGINT halfway through its own import
    except KeyboardInterrupt:
        print("raised inside the import")
        sys.exit(1)
    print("imported", self_interrupting.done, flush=True)
    try:
        time.sleep(10)
    except KeyboardInterrupt:
        print("raised after the import")
        sys.exit(0)
    sys.exit(2)
""")


def test_an_interrupt_during_an_import_is_raised_after_it(tmp_path):
    """A Ctrl-C that lands inside an import (a command's lazy ``import torch``, where a raise can
    abort the process from the library's module initialisation) lets the import finish and is
    raised as soon as it is over (within IMPORT_POLL_S), not a retry interval later."""
    (tmp_path / "self_interrupting.py").write_text(
        "import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nx = sum(range(10**6))\ndone = True\n")
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", IMPORTER, str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True, timeout=30)
    assert (done.returncode, done.stdout.splitlines()) == (0, ["imported True", "raised after the import"]), done
    assert time.monotonic() - started < 8  # not the 10 s sleep


HOLDER = textwrap.dedent("""
    import os, signal, sys
    from sonarsim.core.interrupt import held, install

    install()
    done = False
    try:
        with held():
            os.kill(os.getpid(), signal.SIGINT)
            sum(range(10**6))  # the handler runs here, inside the block
            done = True
    except KeyboardInterrupt:
        print("raised as the block ended", done)
        sys.exit(0)
    sys.exit(1)
""")


def test_a_held_block_runs_whole_and_raises_at_its_end():
    """``held()`` (the staging folder's creation and its cleanup's name): a Ctrl-C inside the block
    lets every statement of it run and is raised as it ends; outside a CLI it changes nothing."""
    from sonarsim.core.interrupt import held

    done = subprocess.run([sys.executable, "-c", HOLDER], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert (done.returncode, done.stdout.strip()) == (0, "raised as the block ended True"), done
    with held():
        pass  # nothing installed here: no record, no raise


def test_in_process_main_keeps_pythons_handling():
    """Importing a package (a test, a notebook) installs nothing: SIGINT keeps Python's handler."""
    import learn  # noqa: F401
    import planning  # noqa: F401
    import sonarsim  # noqa: F401

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
