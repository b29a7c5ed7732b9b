"""One OID pass's view: the batched renderer (``render``), the view with its labels and metadata
(``view``), contact sheets (``gallery``), the display palette and a scenario file's OID views
(``scenario_render``). May import ``core``, ``physics`` and ``world``.
"""
