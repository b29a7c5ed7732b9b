"""The sonar's physical model: the config of the sonar (``config``), materials, the sonar equation,
absorption, sensor presets, vehicle motion and the pass geometry on the host, and the Warp
kernels that cast the rays (private ``_kernels*`` and ``_heightfield``). May import
``sonarsim.core`` only.
"""
