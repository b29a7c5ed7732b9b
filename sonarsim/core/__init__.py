"""The shared base of ``sonarsim``, ``learn`` and ``planning``: the error root and its one
``ConfigError`` (``errors``), atomic file output (``atomic``), the provenance record (``provenance``),
the one ``--device`` rule (``device``), Ctrl-C handling (``interrupt``), up-front job estimates
(``limits``), the CLIs' value types (``argtypes``), the shipped files (``shipped``) and the image
dtypes' ranges (``storable``). Imports the standard library and numpy only: nothing else of ours,
no Warp, no torch.
"""
