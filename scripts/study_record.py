"""Update a study's timing record (``OUT/pipeline_<gpu>.json``) after one of its stages (scripts/study.sh).

Keys: ``wall_s`` (the sum of the stages' seconds: a resumed run keeps the seconds of the stages an
earlier run finished), ``stage_s`` (stage -> seconds, in the order run), ``device_name``, ``commit``
and the provenance record (``sonarsim.core.provenance``), written atomically.

    python scripts/study_record.py --record OUT/pipeline_h100.json --stage store --seconds 21.4 --device cuda
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sonarsim.core.atomic import atomic_write_json
from sonarsim.core.provenance import provenance_record


def device_name(device: str) -> str:
    """The GPU's name where ``device`` is CUDA and one is present, else ``cpu``."""
    if device.startswith("cuda"):
        import torch

        if torch.cuda.is_available():
            return torch.cuda.get_device_name(0)
    return "cpu"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", required=True, help="the JSON record to update")
    parser.add_argument("--stage", required=True, help="the stage that ended")
    parser.add_argument("--seconds", type=float, required=True, help="its wall time [s]")
    parser.add_argument("--device", default="cuda", help="the study's --device")
    args = parser.parse_args()
    path = Path(args.record)
    record = json.loads(path.read_text()) if path.is_file() else {"stage_s": {}}
    record["stage_s"][args.stage] = round(args.seconds, 3)
    name = device_name(args.device)
    record.update(provenance_record(device=name, argv=sys.argv))
    record.update({"wall_s": round(sum(record["stage_s"].values()), 3), "device_name": name,
                   "what": "seconds per stage of scripts/study.sh; wall_s is their sum (stages skipped on a rerun "
                           "keep the seconds of the run that did them)"})
    atomic_write_json(path, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
