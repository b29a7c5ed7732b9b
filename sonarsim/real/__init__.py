"""Real recordings: Humminbird and XTF files read into survey stores (``survey_import``), and
the realism statistics and report that compare a recording with a simulation. May import
every layer below it (``core`` to ``survey``); never the CLI.
"""
