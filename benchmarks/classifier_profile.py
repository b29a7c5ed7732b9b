"""Where a classifier training step's time goes: ``torch.profiler`` over a window of steps.

    python benchmarks/classifier_profile.py --data STORE --out OUT -- --model gmvatr-avg \\
        --encoder-blocks 1,1,1,1 --input-transform db --device cuda [--channels-last]

Everything after ``--`` is ``python -m learn train``'s flags (``--data``, ``--epochs 1``, ``--out``,
``--no-test-eval`` and ``--no-progress`` are set here). The run trains one epoch alone; the steps
``--skip`` to ``--skip + --steps - 1`` of it (after the warm-up: cuDNN's kernel choice, the first
allocations) are recorded with the profiler and timed between two device waits. Writes, with the
config, commit, device and date:

- ``OUT/classifier_profile_<cpu, h100, ...>.json``: ``wall_ms_per_step``, ``device_ms_per_step``
  (the profiler's self device time over the window, None on a CPU), ``host_ms_per_step``,
  ``kernel_launches_per_step``, ``host_waits_per_step`` (``cudaStreamSynchronize`` calls),
  ``batch_norm_device_share`` (the share of the device time in the ``aten`` batch-norm ops, forward
  and backward), and ``top_ops``: the 25 rows with the most self device (or host) time, each with
  its calls;
- ``OUT/classifier_profile_<gpu>.txt``: the profiler's two tables, by device and by host time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

TOP_ROWS = 25
"""Rows of ``top_ops`` and of each table."""


def parse_args(argv=None) -> tuple[argparse.Namespace, list[str]]:
    argv = list(sys.argv[1:] if argv is None else argv)
    train_flags = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset store")
    parser.add_argument("--skip", type=int, default=15, help="steps trained before the window")
    parser.add_argument("--steps", type=int, default=30, help="steps in the window")
    parser.add_argument("--out", default="benchmarks/results", help="folder of the JSON and the tables")
    args = parser.parse_args(own)
    if args.skip < 1 or args.steps < 1:
        parser.error("--skip and --steps must be at least 1")
    return args, train_flags


class StepWindow:
    """Wraps ``learn.classifiers.train.train_step``: profiles and times steps ``skip`` to
    ``skip + steps - 1``, waiting for the device at both ends of the window."""

    def __init__(self, train_step, *, skip: int, steps: int) -> None:
        import torch

        self.train_step, self.skip, self.steps = train_step, skip, steps
        self.cuda = torch.cuda.is_available()
        self._wait = torch.cuda.synchronize if self.cuda else (lambda: None)
        self.count, self.wall_s, self.profile = 0, None, None
        self._started = 0.0

    def __call__(self, run, stack):
        from torch.profiler import ProfilerActivity, profile

        if self.count == self.skip:
            self._wait()
            activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if self.cuda else [])
            self.profile = profile(activities=activities)
            self.profile.__enter__()
            self._started = time.perf_counter()
        loss = self.train_step(run, stack)
        self.count += 1
        if self.count == self.skip + self.steps:
            self._wait()
            self.wall_s = time.perf_counter() - self._started
            self.profile.__exit__(None, None, None)
        return loss


def summarise(window: StepWindow, events) -> dict:
    """The JSON's figures from a finished window and its ``key_averages()``."""
    from torch.autograd import DeviceType

    steps = window.steps
    # the kernels' own rows (a host op's row repeats the time of the kernels it launched)
    device_total_us = sum(e.self_device_time_total for e in events if e.device_type == DeviceType.CUDA)
    host_total_us = sum(e.self_cpu_time_total for e in events)
    calls = {e.key: int(e.count) for e in events}
    batch_norm_us = sum(e.self_device_time_total for e in events if e.key.startswith("aten::") and "batch_norm" in e.key)
    rank = "self_device_time_total" if window.cuda else "self_cpu_time_total"
    top = sorted(events, key=lambda e: getattr(e, rank), reverse=True)[:TOP_ROWS]
    return {
        "steps": steps,
        "wall_ms_per_step": round(window.wall_s * 1e3 / steps, 3),
        "device_ms_per_step": round(device_total_us / 1e3 / steps, 3) if window.cuda else None,
        "host_ms_per_step": round(host_total_us / 1e3 / steps, 3),
        "kernel_launches_per_step": round((calls.get("cudaLaunchKernel", 0) + calls.get("cudaLaunchKernelExC", 0))
                                          / steps, 1),
        "host_waits_per_step": round(calls.get("cudaStreamSynchronize", 0) / steps, 2),
        "batch_norm_device_share": round(batch_norm_us / device_total_us, 4) if device_total_us else None,
        "top_ops": [{"name": e.key, "self_device_ms": round(float(e.self_device_time_total) / 1e3, 3),
                     "self_host_ms": round(float(e.self_cpu_time_total) / 1e3, 3), "calls": int(e.count)} for e in top],
    }


def tables(window: StepWindow, events) -> str:
    parts = [f"{window.steps} steps: {window.wall_s:.3f} s wall, {window.wall_s / window.steps * 1e3:.1f} ms a step"]
    if window.cuda:
        parts.append(events.table(sort_by="self_cuda_time_total", row_limit=TOP_ROWS))
    parts.append(events.table(sort_by="self_cpu_time_total", row_limit=TOP_ROWS))
    return "\n".join(parts) + "\n"


def main(argv=None) -> int:
    args, train_flags = parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import torch

    import learn.classifiers.train as train
    from learn.cli.main import main as learn_main
    from sonarsim.core.atomic import atomic_write_json, atomic_write_text, written_together
    from sonarsim.core.provenance import device_short_name, provenance_record

    window = StepWindow(train.train_step, skip=args.skip, steps=args.steps)
    train.train_step = window  # _train_epoch looks the step up in the module at every call
    try:
        with tempfile.TemporaryDirectory(prefix="classifier_profile_") as work:
            status = learn_main(["train", "--data", args.data, *train_flags, "--epochs", "1", "--out",
                                 str(Path(work) / "model.pt"), "--no-test-eval", "--no-progress"])
    finally:
        train.train_step = window.train_step
    if status != 0:
        return status
    if window.wall_s is None:
        print(f"error: the epoch had {window.count} steps, fewer than --skip + --steps = {args.skip + args.steps}; "
              "lower them or use a larger store", file=sys.stderr)
        return 2
    device = "cuda" if window.cuda else "cpu"
    device_name = torch.cuda.get_device_name(0) if window.cuda else "cpu"
    short = device_short_name("cuda:0" if window.cuda else "cpu", device_name)
    out = Path(args.out)
    events = window.profile.key_averages()  # aggregated once, for the JSON and the tables
    record = {"benchmark": "classifier_profile", "device_name": device_name,
              "config": {"data": args.data, "skip": args.skip, "steps": args.steps, "train_flags": train_flags},
              **summarise(window, events), **provenance_record(device=device, argv=sys.argv)}
    with written_together(out / f"classifier_profile_{short}.json", out / f"classifier_profile_{short}.txt") as (js, txt):
        atomic_write_json(js, record)
        atomic_write_text(txt, tables(window, events))
    print(f"{args.steps} steps: {record['wall_ms_per_step']:.1f} ms a step of wall time, device "
          f"{record['device_ms_per_step']} ms, host {record['host_ms_per_step']:.1f} ms; "
          f"wrote {out / f'classifier_profile_{short}.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
