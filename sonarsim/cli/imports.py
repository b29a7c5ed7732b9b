"""``python -m sonarsim import RECORDING --out STORE``: a real recording into a survey store.

Humminbird side imaging recordings (``NAME.DAT`` with its folder ``NAME/`` of ``.SON``/``.IDX``
files, ``sonarsim.real.humminbird``) and XTF files (``.xtf``, through pyxtf, ``sonarsim.real.xtf_import``)
become stores of the layout ``python -m sonarsim swath`` writes (``sonarsim.real.survey_import``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sonarsim.core.argtypes import finite_float, path_text
from sonarsim.core.errors import ConfigError


def add_import_parser(sub, fmt) -> None:
    p = sub.add_parser("import", formatter_class=fmt,
                       help="read a real recording (Humminbird .DAT, XTF) into a survey store",
                       description="Read a Humminbird side imaging recording (NAME.DAT beside its folder NAME/ of "
                                   "B002/B003 .SON and .IDX files) or an XTF file into a new survey store at --out, "
                                   "of the layout python -m sonarsim swath writes.")
    p.add_argument("recording", type=path_text, metavar="RECORDING", help="NAME.DAT or FILE.xtf")
    p.add_argument("--out", required=True, type=path_text, metavar="DIR", help="survey store (a new directory)")
    p.add_argument("--temperature-c", type=finite_float, default=10.0,
                   help="water temperature of the sound speed that sets a Humminbird sample's slant range [C]")
    p.add_argument("--png", type=path_text, metavar="FILE.png", help="also write the waterfall image")


def cmd_import(args) -> int:
    from sonarsim.core.atomic import check_output_path, written_together
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.store import check_store_path, open_survey, read_line, waterfall_display, write_png

    path = Path(args.recording)
    if not path.is_file():
        raise ConfigError(f"RECORDING {path}: no such file (give NAME.DAT of a Humminbird recording or FILE.xtf)")
    if args.png is not None and Path(args.png).suffix.lower() != ".png":
        raise ConfigError(f"--png {args.png} must end in .png")
    check_store_path(args.out)
    provenance = provenance_record(device="cpu", argv=sys.argv)
    suffix = path.suffix.lower()
    if suffix not in (".dat", ".xtf"):
        raise ConfigError(f"RECORDING {path}: unknown format {suffix or '(no suffix)'}; give NAME.DAT (Humminbird) "
                          "or FILE.xtf")
    if suffix == ".dat" and not 0.0 <= args.temperature_c <= 40.0:
        raise ConfigError(f"--temperature-c must lie in 0 to 40 C (got {args.temperature_c:g})")
    if args.png is not None:
        check_output_path(args.png, what="--png")
    # the store and the PNG are staged and published together (sonarsim.core.atomic.written_together)
    with written_together(args.out, args.png) as (out, png):
        if suffix == ".dat":
            from sonarsim.real.humminbird import imported_line, read_recording, source_record
            from sonarsim.real.survey_import import write_imported_survey

            recording = read_recording(path)
            line, bin_size_m = imported_line(recording, temperature_c=args.temperature_c)
            write_imported_survey(out, [line], bin_size_m=bin_size_m, provenance=provenance,
                                  source=source_record(path, recording, bin_size_m, args.temperature_c))
        else:
            from sonarsim.real.xtf_import import import_xtf

            import_xtf(path, out, provenance=provenance)
        if png:
            write_png(png, waterfall_display(read_line(open_survey(out), 0)))
    outputs = [args.out] + ([args.png] if args.png else [])
    print("\n".join(outputs))
    return 0
