"""Write bathymetry.npz, the seabed of examples/bathymetry/sand_wave.toml: a 110 m x 60 m grid at
0.5 m, a gentle slope with a sand wave (1.2 m high, 18 m long) running north-south. Heights are
metres above the reference plane z = 0. Run from the repository root:

    python examples/bathymetry/make_bathymetry.py
"""

import io
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_bytes

resolution_m = 0.5
x = np.arange(-30.0, 80.0 + resolution_m, resolution_m)
y = np.arange(-30.0, 30.0 + resolution_m, resolution_m)
gx, gy = np.meshgrid(x, y)  # rows along y (north), columns along x (east)
height_m = 0.004 * gy + 0.6 * np.sin(2 * np.pi * gx / 18.0) - 0.6
buffer = io.BytesIO()
np.savez_compressed(buffer, height_m=height_m.astype(np.float32), resolution_m=np.float32(resolution_m),
                    origin_xy_m=np.array([x[0], y[0]], dtype=np.float32))
atomic_write_bytes(Path(__file__).with_name("bathymetry.npz"), buffer.getvalue())
