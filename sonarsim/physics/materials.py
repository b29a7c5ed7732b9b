"""Backscatter of the physical model's materials: a diffuse Lambert term plus a specular lobe.

Per unit area of a facet seen at incidence ``theta`` (between the facet normal and the direction
back to the sonar) the backscattering cross-section per unit area per steradian (the acoustic
convention: the ASA's acoustical terminology defines the surface backscattering coefficient as the
differential scattering cross-section per unit area in the direction back to the source, unit
1/sr; asastandards.org, underwater acoustics, term 8.41) is

    sigma(theta) = mu * cos^2(theta)                                             (Lambert)
                 + R^2 / (8 pi s^2 cos^4(theta)) * exp(-tan^2(theta) / (2 s^2))   (specular)

The diffuse term is Lambert's law, the usual model of rough seabeds and weathered surfaces at
high frequency (APL-UW high-frequency ocean environmental acoustic models handbook, 1994, gives
Lambert parameters of about -27 dB for sand, -33 dB for mud and silt, -20 dB for gravel). The
specular term is the Kirchhoff (geometric optics) facet model of a surface whose slopes are
Gaussian with RMS slope ``s`` and whose normal-incidence power reflection coefficient is R^2, in
the per-steradian convention in which seafloor scattering strengths are quoted (Jackson and
Richardson, High-Frequency Seafloor Acoustics, Springer 2007). The radar sigma0 form of the same
lobe, R^2 exp(-tan^2 / 2 s^2) / (2 s^2 cos^4), is per unit area without the per-steradian 4 pi: 4 pi
(11 dB) stronger than the Lambert mu it is added to. The normalisation is checked from first
principles (tests/test_physics_lobe.py): a large flat plate of these facets under a monostatic
sonar at height h returns, summed over the plate as sigma dA / r^4, what a mirror of the same R^2
returns from its image source at 2 h, R^2 / (4 h^2), and no material returns more than a perfect
mirror. The split into a Lambertian and a specular lobe is the one Bell and Linnett (1997) and
Gueriot and Sintes (2010) use in their side scan ray tracers. The lobe's half-power half-width is
about ``atan(1.18 s)``: s = 0.1 gives 7 deg, s = 0.2 gives 13 deg, the 5 to 15 deg of smooth
man-made surfaces; rock and sediment have no lobe.

``LOBE_SCALES`` holds the lobe's normalisation per physics version: 'physical-2' is the acoustic
form above; 'physical' (the first physical model, kept so that its stores still verify) used the
radar form. Strengths are in dB re 1 m^2/(m^2 sr). The renderer's images are in units of
``IMAGE_REFERENCE_DB`` (a Lambert seabed of that strength seen at normal incidence reads 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sonarsim.core.errors import ConfigError

IMAGE_REFERENCE_DB = -25.0
"""Backscatter strength of one image unit [dB re 1 m^2/(m^2 sr)] (keeps sand near the legacy scale)."""

ACOUSTIC_LOBE_SCALE = 4.0 * math.pi
"""Factor between the radar sigma0 form of the Kirchhoff lobe and the acoustic one (per steradian)."""
LOBE_SCALES: dict[str, float] = {"physical": 1.0, "physical-2": ACOUSTIC_LOBE_SCALE}
"""Divisor of the radar-form lobe R^2 exp(-tan^2/2s^2) / (2 s^2 cos^4) per physics version."""


def lobe_scale(physics_version: str) -> float:
    """The lobe's divisor of a physical model's version (``LOBE_SCALES``)."""
    if physics_version not in LOBE_SCALES:
        raise ConfigError(f"physics_version {physics_version!r} has no specular lobe (one of {', '.join(LOBE_SCALES)})")
    return LOBE_SCALES[physics_version]


@dataclass(frozen=True)
class Material:
    """Scattering parameters of one surface."""

    lambert_db: float
    """Lambert parameter mu [dB re 1 m^2/(m^2 sr)]: diffuse sigma = mu cos^2(incidence)."""
    reflection_db: float = -math.inf
    """Normal-incidence power reflection coefficient R^2 of the specular lobe [dB]; -inf: none."""
    rms_slope: float = 0.1
    """RMS slope s of the surface's micro-facets (width of the specular lobe) [rad]."""

    @property
    def lambert(self) -> float:
        """mu in image units (linear)."""
        return 10.0 ** ((self.lambert_db - IMAGE_REFERENCE_DB) / 10.0)

    @property
    def specular(self) -> float:
        """R^2 in image units (linear); 0 without a lobe."""
        if self.reflection_db == -math.inf:
            return 0.0
        return 10.0 ** ((self.reflection_db - IMAGE_REFERENCE_DB) / 10.0)

    def sigma(self, incidence_rad, *, scale: float = ACOUSTIC_LOBE_SCALE):
        """Backscatter cross-section per unit area per steradian at an incidence [image units]
        (numpy or float): Lambert plus the lobe divided by ``scale`` (``LOBE_SCALES``)."""
        import numpy as np

        c = np.cos(incidence_rad)
        out = self.lambert * c * c
        if self.specular > 0:
            t = np.tan(incidence_rad)
            s2 = self.rms_slope**2
            out = out + self.specular / (scale * 2 * s2 * c**4) * np.exp(-t * t / (2 * s2))
        return out


# Man-made surfaces: steel and smooth plastic reflect strongly (R^2 of steel in water about 0.88,
# of hard plastic about 0.1 to 0.3); concrete is rougher and reflects less. Lobes (half-power
# half-widths): steel 8 deg, plastic 10 deg, concrete 16 deg (weathered, fouled surfaces). Diffuse
# parts tens of dB below the mirror return, as for weathered objects.
MATERIALS: dict[str, Material] = {
    "steel": Material(lambert_db=-18.0, reflection_db=-0.6, rms_slope=0.12),
    "plastic": Material(lambert_db=-20.0, reflection_db=-7.0, rms_slope=0.15),
    "concrete": Material(lambert_db=-15.0, reflection_db=-10.0, rms_slope=0.25),
    "rock": Material(lambert_db=-15.0),
    "sand": Material(lambert_db=-27.0),
    "mud": Material(lambert_db=-33.0),
    "gravel": Material(lambert_db=-20.0),
}
"""Named materials of the physical model."""

CLASS_MATERIALS: dict[str, tuple[str, ...]] = {
    "cylinder": ("steel", "plastic"),
    "cone": ("steel", "plastic", "concrete"),
    "block": ("concrete", "steel"),
    "pyramid": ("concrete", "steel"),
    "rock": ("rock",),
}
"""Materials a class is made of (one drawn uniformly per scene)."""
