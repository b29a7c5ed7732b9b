"""One OID pass's view: the batched renderer (``render``), the view with its labels and metadata
(``view``), contact sheets (``gallery``), the display palette and a scenario file's OID views
(``scenario_render``). May import ``core``, ``physics`` and ``world``; ``scenario_render``
builds a scenario's survey from ``sonarsim.survey`` lazily, inside its functions.
"""
