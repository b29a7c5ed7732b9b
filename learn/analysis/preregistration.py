"""The pre-registration: every setting of a study fixed in a file before the test split is read.

``results/preregistration.json`` holds ``settings`` (every stage's settings, as the study
passes them: store sizes and seeds, models, epochs and patience, V-QF variants, gradient steps,
the policy store, view counts, stopping rules, resamples, the arms), the commit and the
provenance record of the moment it was written. :func:`check_preregistration` compares a run's
settings with the file's and refuses any difference, naming each setting that differs; the
study's stages that read the test split call it first (``scripts/study.sh``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from sonarsim.core.atomic import atomic_write_json
from sonarsim.core.provenance import provenance_record

from sonarsim.core.errors import ConfigError

__all__ = ["PREREGISTRATION_FORMAT", "check_preregistration", "differences", "write_preregistration"]

PREREGISTRATION_FORMAT = "learn.preregistration/1"
"""Format tag of the pre-registration file."""


def differences(registered: Any, run: Any, prefix: str = "") -> list[str]:
    """Dotted names of the settings that differ between two settings trees (missing on one side included)."""
    if isinstance(registered, dict) and isinstance(run, dict):
        found = []
        for key in sorted(set(registered) | set(run)):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in registered or key not in run:
                found.append(name)
            else:
                found.extend(differences(registered[key], run[key], name))
        return found
    return [] if registered == run else [prefix or "(settings)"]


def write_preregistration(settings: dict[str, Any], out: str | Path) -> Path:
    """Write the pre-registration of ``settings`` to ``out`` atomically.

    Args:
        settings: the study's settings (JSON-serialisable tree).
        out: the file.

    Returns:
        The written path.
    """
    if not isinstance(settings, dict) or not settings:
        raise ConfigError("the pre-registration needs a non-empty settings object")
    record = {"format": PREREGISTRATION_FORMAT, "settings": settings,
              "what": "every setting of the study, fixed before the test split is read; a run whose settings differ "
                      "is refused (learn.analysis.preregistration.check_preregistration)"}
    record.update(provenance_record(device=None, argv=sys.argv))
    return atomic_write_json(out, record)


def check_preregistration(path: str | Path, settings: dict[str, Any]) -> dict[str, Any]:
    """Refuse a run whose settings differ from the pre-registration's.

    Args:
        path: the pre-registration file.
        settings: the run's settings.

    Returns:
        The pre-registration record.

    Raises:
        ConfigError: the file is missing or unreadable, or a setting differs (each named).
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"pre-registration {path} not found: write it before the test split is read "
                          "(python -m learn preregister --settings S --out FILE)") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"pre-registration {path} is unreadable ({type(exc).__name__})") from None
    if not isinstance(record, dict) or record.get("format") != PREREGISTRATION_FORMAT:
        raise ConfigError(f"{path} is not a {PREREGISTRATION_FORMAT} file")
    changed = differences(record.get("settings"), settings)
    if changed:
        shown = ", ".join(changed[:8]) + (f" and {len(changed) - 8} more" if len(changed) > 8 else "")
        raise ConfigError(f"the run's settings differ from the pre-registration {path} (commit "
                          f"{str(record.get('commit'))[:12]}) in: {shown}; run with the registered settings, or "
                          "register new ones before the test split is read")
    return record
