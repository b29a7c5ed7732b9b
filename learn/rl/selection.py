"""Choosing among V-QF variants on validation: ``python -m learn select-policy``.

Runs of one classifier that differ only in their options (Double DQN, n-step returns, the
posterior in the state, the dueling head) are compared by the greedy validation return their
sidecars record; the best is copied, with its sidecar and training log, to the policy's own name
(``policies/vqf-KIND.pt``), and the sidecar then lists every candidate and its return. The test
split plays no part.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.errors import ConfigError

__all__ = ["select_policy"]


def select_policy(candidates: list[str | Path], out: str | Path) -> dict[str, Any]:
    """Copy the candidate V-QF with the best validation return to ``out`` (module docstring).

    Returns:
        The selected candidate's new sidecar.
    """
    from sonarsim.core.atomic import atomic_write_files, check_output_path

    from learn.classifiers.checkpoint import CHECKPOINT_COMPANIONS
    from learn.rl.policy_checkpoint import load_policy_checkpoint

    out = check_output_path(out, what="--out", companions=CHECKPOINT_COMPANIONS)
    if out.suffix != ".pt":
        raise ConfigError(f"out_path must name a .pt weights file (got {out})", fields=('out_path',))
    loaded = [load_policy_checkpoint(path) for path in candidates]
    if len({str(p.sidecar.get("classifier", {}).get("weights_sha256")) for p in loaded}) != 1:
        raise ConfigError("the candidates were trained on different classifiers; select among one classifier's runs")
    returns = [float(p.sidecar["val_metrics"]["mean_reward"]) for p in loaded]
    best = int(np.argmax(returns))  # the first of equal maxima
    chosen = loaded[best]
    if out.parent.resolve() != chosen.path.parent.resolve():
        raise ConfigError(f"out_path {out} must sit beside the candidates (their classifier paths are relative)", fields=('out_path',))
    sidecar = dict(chosen.sidecar)
    sidecar["weights_file"] = out.name
    sidecar["selection"] = {"rule": "highest val mean return (greedy), ties: first listed", "selected": chosen.path.name,
                            "candidates": {p.path.name: r for p, r in zip(loaded, returns)}}
    text = json.dumps(sidecar, indent=2, default=str) + "\n"
    files = {out: chosen.path.read_bytes(), out.with_suffix(".json"): text.encode()}
    # the chosen run's training log travels with it, so that its curve can be drawn under the new name
    log = chosen.path.with_name(chosen.path.stem + ".train-log.csv")
    if log.is_file():
        files[out.with_name(out.stem + ".train-log.csv")] = log.read_bytes()
    # weights, sidecar and log change together, as every checkpoint's (learn.classifiers.checkpoint)
    atomic_write_files(files)
    return sidecar
