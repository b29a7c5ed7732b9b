"""V-QF gradient steps per second on one device, alone and with several runs sharing it.

    python benchmarks/vqf_throughput.py --device cuda --seconds 60 --concurrency 1 3 9 --groups 9 --out results/performance

Each run is :func:`learn.rl.dqn.train_dqn` at the pipeline's settings (256 environments, 8 gradient
steps per iteration, batch 1024; ``--flags`` adds a variant's options, e.g. ``--double --n-step 3``)
on seeded random features of the default size (1,400 policy-training targets, 800 validation
targets, K = 6, F = 96) with a randomly initialised GMVATR + AVG head as the frozen classifier: the
cost of a step does not depend on what the features mean. Every run stops at its time limit, so
the sidecar's gradient steps over its wall time is the rate. ``--concurrency`` starts that many
runs at once as separate processes; ``--groups`` trains that many runs in one process as one batched
group (:mod:`learn.rl.dqn_group`), as ``scripts/pipeline.sh`` does (one group per variant); on CUDA each
group is timed twice, its step replayed as a CUDA graph (the default) and launched kernel by kernel
(``--no-cuda-graph``). ``--flags`` may also set ``--envs`` and ``--updates-per-iteration`` (the
three-seed run's 1024 and 32), any of train-policy's flags in fact. Writes
``OUT/vqf_throughput_<cpu, h100, ...>.json`` and ``.md`` after every concurrency level, with the
time 10^5 gradient steps would take at that rate.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FEATURE_DIM = 96
"""The default compact encoder's feature size (its last stage width)."""


def _tables(seed: int):
    from learn.classifiers.features import FeatureSet

    rng = np.random.default_rng(seed)

    def table(count: int) -> FeatureSet:
        features = np.abs(rng.normal(size=(count, 6, FEATURE_DIM))).astype(np.float32)
        angles = np.tile(np.arange(6, dtype=np.float32) * (np.pi / 3), (count, 1))
        return FeatureSet(features, angles, rng.integers(0, 5, count))

    return table(1400), table(800)


def worker(args: argparse.Namespace) -> None:
    """One timed process of ``args.group`` runs (a subprocess of :func:`main`); the sidecars are the result."""
    import torch

    from learn.cli.base import add_config_flags, config_kwargs
    from learn.core.config import EncoderConfig, ModelConfig
    from learn.rl.dqn import DQNConfig, train_dqn
    from learn.rl.dqn_group import GroupMember, train_dqn_group
    from learn.classifiers.factory import build_model
    from learn.cli.policy import DQN_FLAGS

    # --flags are train-policy's own (learn.cli.policy.DQN_FLAGS), parsed as it parses them.
    flag_parser = argparse.ArgumentParser(prog="--flags")
    add_config_flags(flag_parser, DQNConfig, DQN_FLAGS)
    chosen = config_kwargs(flag_parser.parse_args(shlex.split(args.flags)), DQN_FLAGS)
    seeds = range(args.seed, args.seed + args.group)
    # A short random warm-up and frequent log rows: the rate is read from the rows after learning starts.
    cfgs = [DQNConfig(**{**chosen, "gradient_steps": 10**7, "time_limit_s": args.seconds, "plateau_patience": None,
                         "device": args.device, "learning_starts": 2048, "log_every_steps": chosen["env_count"] * 5,
                         "seed": seed, "progress": False})
            for seed in seeds]
    members = []
    for seed in seeds:
        torch.manual_seed(seed)
        classifier = build_model(ModelConfig(kind="gmvatr-avg", encoder=EncoderConfig(stage_blocks=(1, 1, 1, 1)))).eval()
        train_data, val_data = _tables(seed)
        members.append(GroupMember(train_data, val_data, classifier, Path(args.worker) / f"run{seed}.pt"))
    if args.group == 1:
        member = members[0]
        train_dqn(cfgs[0], member.train_data, member.val_data, member.classifier, out_path=member.out_path)
    else:
        train_dqn_group(cfgs, members)


def _rate(log: Path) -> float:
    """Gradient steps per second between the first and the last training-log row with learning on
    (validation evaluations in between count, as in a real run)."""
    import csv

    rows = [r for r in csv.DictReader(log.open()) if r["split"] == "train" and int(r["gradient_steps"]) > 0]
    if len(rows) < 2:
        raise SystemExit(f"error: fewer than two log rows with learning in {log}; raise --seconds")
    first, last = rows[0], rows[-1]
    return (int(last["gradient_steps"]) - int(first["gradient_steps"])) / (float(last["wall_s"]) - float(first["wall_s"]))


def _level(args: argparse.Namespace, processes: int, group: int, graph: bool, folder: Path) -> dict:
    # One math thread a process, as scripts/pipeline.sh runs them (more would oversubscribe the cores).
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    starts = [process * group for process in range(processes)]
    children = [subprocess.Popen([sys.executable, __file__, "--worker", str(folder), "--seed", str(start),
                                  "--group", str(group), "--seconds", str(args.seconds), "--device", args.device,
                                  "--flags", args.flags + ("" if graph else " --no-cuda-graph")], env=env)
                for start in starts]
    if any(child.wait() != 0 for child in children):
        raise SystemExit(f"error: a process at {processes} x {group} runs failed")
    seeds = range(processes * group)
    sidecars = [json.loads((folder / f"run{seed}.json").read_text()) for seed in seeds]
    rates = [_rate(folder / f"run{seed}.train-log.csv") for seed in seeds]
    return {"processes": processes, "runs_per_process": group, "concurrency": processes * group,
            "cuda_graph": graph and group > 1 and args.device.startswith("cuda"),
            "gradient_steps_per_s_each": rates, "gradient_steps_per_s_total": float(sum(rates)),
            "minutes_for_1e5_steps_each": 1e5 / min(rates) / 60.0, "device": sidecars[0]["device"]}


def _device_names(device: str) -> tuple[str, str]:
    """The device's name and the file suffix: ('NVIDIA H100 80GB HBM3', 'h100'), or the CPU's model and 'cpu'."""
    import torch

    from sonarsim.core.provenance import cpu_model, device_short_name

    if not device.startswith("cuda"):
        return f"{cpu_model()} ({os.cpu_count()} cores)", "cpu"
    name = torch.cuda.get_device_name(torch.device(device))
    return name, device_short_name(device, name)


def _write(out: Path, record: dict, suffix: str) -> None:
    from sonarsim.core.atomic import atomic_write_json, atomic_write_text, written_together

    lines = [f"## V-QF training throughput ({record['device_name']}, commit {record['commit'][:7]}, {record['date_utc']})", "",
             f"`{record['command']}`: each run {record['seconds']} s, flags `{record['flags'] or 'none'}`.", "",
             "| processes | runs per process (a group) | CUDA graph | gradient steps/s per run | all runs | "
             "minutes for 10^5 steps per run |",
             "| ---: | ---: | :---: | ---: | ---: | ---: |"]
    for level in record["levels"]:
        each = level["gradient_steps_per_s_each"]
        graph = {True: "yes", False: "no"}.get(level.get("cuda_graph"), "n/a")
        lines.append(f"| {level.get('processes', level['concurrency'])} | {level.get('runs_per_process', 1)} | {graph} | "
                     f"{min(each):.1f} to {max(each):.1f} | "
                     f"{level['gradient_steps_per_s_total']:.1f} | {level['minutes_for_1e5_steps_each']:.1f} |")
    with written_together(out / f"vqf_throughput_{suffix}.json", out / f"vqf_throughput_{suffix}.md") as (js, md):
        atomic_write_json(js, record)
        atomic_write_text(md, "\n".join(lines) + "\n")


def _portable_args(args: list[str]) -> list[str]:
    """The arguments as the results files show them: an --out folder outside the repository (a lent
    machine's output folder) is written OUT, one inside it relative to the repository."""
    root = Path(__file__).resolve().parents[1]
    shown = list(args)
    for index, arg in enumerate(shown[:-1]):
        if arg == "--out":
            folder = Path(shown[index + 1]).resolve()
            shown[index + 1] = str(folder.relative_to(root)) if folder.is_relative_to(root) else "OUT"
    return shown


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--device", default="cuda", help="torch device")
    parser.add_argument("--seconds", type=float, default=60.0, help="wall time of each run [s]")
    parser.add_argument("--concurrency", type=int, nargs="*", default=[1, 3, 9],
                        help="runs at once, one process each")
    parser.add_argument("--groups", type=int, nargs="*", default=[],
                        help="runs at once in one process, as one batched group (learn.rl.dqn_group)")
    parser.add_argument("--flags", default="", help="variant options, e.g. '--double --n-step 3'")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "results" / "performance"),
                        help="folder for the JSON and Markdown")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--group", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    from sonarsim.core.provenance import provenance_record

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device_name, suffix = _device_names(args.device)
    shown = _portable_args(argv if argv is not None else sys.argv[1:])
    record = {"command": "python benchmarks/vqf_throughput.py " + shlex.join(shown),
              "seconds": args.seconds, "flags": args.flags, "device_name": device_name,
              **provenance_record(device=None, argv=[sys.argv[0], *shown]), "levels": []}
    graph_modes = (True, False) if args.device.startswith("cuda") else (True,)
    levels = [(count, 1, True) for count in args.concurrency] + [
        (1, group, graph) for group in args.groups for graph in graph_modes]
    for processes, group, graph in levels:
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as folder:
            level = _level(args, processes, group, graph, Path(folder))
        level["wall_s"] = round(time.perf_counter() - started, 1)
        record["levels"].append(level)
        record["device"] = level["device"]
        _write(out, record, suffix)
        print(f"{processes} process(es) x {group} run(s){' (CUDA graph)' if level['cuda_graph'] else ''}: "
              f"{level['gradient_steps_per_s_total']:.1f} gradient steps/s "
              f"in all, {level['minutes_for_1e5_steps_each']:.1f} min for 1e5 per run", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
