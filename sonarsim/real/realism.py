"""Statistics of one survey line's waterfalls, the same for a recording and a simulation.

Every statistic is computed per side on a line read from a survey store (``swath_store.read_line``)
with the slant-range bin size and the per-ping altitude, assuming a flat seabed for the geometry:

- ``grazing_profile``: mean intensity against the grazing angle ``asin(altitude / slant range)``,
  relative to the side's mean over ``REFERENCE_GRAZING_DEG`` (so that stores of different units,
  8-bit counts and linear intensity, compare), in dB.
- ``first_returns``: the slant range of the first bottom return per ping: the first bin past
  ``RINGDOWN_M`` whose along-track-smoothed intensity exceeds half way (on a log scale) between the
  water column's level and the seabed's just beyond; compared with the recorded altitude.
- ``homogeneous_windows``: windows of ``WINDOW_PINGS`` x ``WINDOW_BINS`` on seabed at grazing
  angles within ``WINDOW_GRAZING_DEG``, flattened by the side's mean against range; the quarter
  whose block means (4 pings x 8 bins, even pings only) vary least are the homogeneous seabed,
  and their odd pings are measured (so the choice does not bias the statistics).
- ``intensity_statistics``: on those windows, each divided by its own mean: contrast std / mean,
  the normalised second moment m2 = <I^2> / <I>^2 and the K-distribution shape by moments,
  ``nu = 1 / (m2 / (1 + 1 / L) - 1)`` for L looks, from m2 = (1 + 1 / L)(1 + 1 / nu) (L = 1
  here: the shape of a single-look K intensity; infinite, reported as None, where m2 <= 1 + 1 / L:
  Rayleigh speckle or smoother).
- ``correlation_lengths``: along- and across-track autocorrelation of the whole windows (mean
  removed), and the lag where it first falls below 1 / e, interpolated, in metres.
- ``shadow_contrast``: on the range-flattened image smoothed over ``SHADOW_SMOOTH`` pings x bins,
  shadows, on the image over its ``SHADOW_REFERENCE_PERCENTILE`` per bin, are the pixels more than ``SHADOW_SIGMAS`` robust standard deviations (1.4826 x the
  median absolute deviation) below the side's median: a threshold that an affine change of units
  (a logarithmic display scale) leaves in place. The contrast is the mean of shadow pixels over
  the mean of the others, in dB, and their separation in the others' standard deviations (also
  unchanged by an affine scale), with the shadow fraction.
"""

from __future__ import annotations

import math

import numpy as np

REFERENCE_GRAZING_DEG = (20.0, 40.0)
GRAZING_EDGES_DEG = np.arange(2.0, 72.0, 2.0)
RINGDOWN_M = 0.3
"""Slant range next to the transducer skipped by the first-return search (its ring-down) [m]."""
WINDOW_PINGS, WINDOW_BINS = 64, 64
WINDOW_GRAZING_DEG = (15.0, 35.0)
SHADOW_SMOOTH = 5
SHADOW_SIGMAS = 3.0
SHADOW_REFERENCE_PERCENTILE = 75.0
"""Shadows are found on the image over this percentile per bin (the lit seabed's level where
shadows are most of a range's pixels)."""
E_FOLD = 1.0 / math.e
LOOKS = 1


def slant_range_m(bins: int, bin_size_m: float) -> np.ndarray:
    """Bin centres [m], float64 [bins]."""
    return (np.arange(bins) + 0.5) * bin_size_m


def grazing_deg(altitude_m: np.ndarray, range_m: np.ndarray) -> np.ndarray:
    """Grazing angle [deg] of a flat seabed, float64 [ping, bin]; NaN in the water column."""
    ratio = altitude_m[:, None] / range_m[None, :]
    with np.errstate(invalid="ignore"):
        return np.where(ratio < 1.0, np.degrees(np.arcsin(np.minimum(ratio, 1.0))), np.nan)


def grazing_profile(image: np.ndarray, altitude_m: np.ndarray, bin_size_m: float, valid: np.ndarray) -> dict:
    """Mean intensity per grazing-angle bin relative to the reference band [dB].

    Args:
        image: float [ping, bin]. altitude_m: [ping]. valid: bool [ping, bin] (bins to use).
    Returns: {"grazing_deg": centres, "relative_db": [n] (None where empty)}.
    """
    angle = grazing_deg(altitude_m, slant_range_m(image.shape[1], bin_size_m))
    use = valid & np.isfinite(angle)
    ref = use & (angle >= REFERENCE_GRAZING_DEG[0]) & (angle < REFERENCE_GRAZING_DEG[1])
    reference = float(image[ref].mean()) if ref.any() else float("nan")
    which = np.digitize(angle[use], GRAZING_EDGES_DEG) - 1
    values = image[use].astype(np.float64)
    n = len(GRAZING_EDGES_DEG) - 1
    inside = (which >= 0) & (which < n)
    sums = np.bincount(which[inside], values[inside], minlength=n)
    counts = np.bincount(which[inside], minlength=n)
    out = []
    for s, c in zip(sums, counts):
        out.append(None if c < 50 or s <= 0 or not reference > 0 else 10.0 * math.log10(s / c / reference))
    centres = 0.5 * (GRAZING_EDGES_DEG[1:] + GRAZING_EDGES_DEG[:-1])
    return {"grazing_deg": centres.tolist(), "relative_db": out}


def _smooth_pings(image: np.ndarray, half: int) -> np.ndarray:
    """Running mean over 2 half + 1 pings (edges use what is there)."""
    c = np.cumsum(np.pad(image.astype(np.float64), ((half + 1, half), (0, 0)), mode="edge"), axis=0)
    return (c[2 * half + 1:] - c[: -2 * half - 1]) / (2 * half + 1)


def first_returns(image: np.ndarray, altitude_m: np.ndarray, bin_size_m: float, *, smooth_pings: int = 5) -> dict:
    """First bottom return per ping (module docstring) against the recorded altitude.

    Returns: {"first_return_m": [ping] (NaN where none), "altitude_m": [ping], "offset_m_median",
    "offset_m_p10", "offset_m_p90", "found_fraction"}.
    """
    profile = np.log(np.maximum(_smooth_pings(image, smooth_pings), 1e-12))
    start = int(math.ceil(RINGDOWN_M / bin_size_m))
    found = np.full(len(image), np.nan)
    for i, row in enumerate(profile):
        a = int(altitude_m[i] / bin_size_m)
        lo, hi = max(start, a // 2), min(len(row), 2 * a + 10)
        if hi - lo < 4:
            continue
        water = np.median(row[start:max(start + 1, lo)]) if lo > start else row[start]
        seabed = np.percentile(row[lo:hi], 90)
        above = np.nonzero(row[lo:hi] > 0.5 * (water + seabed))[0]
        if above.size and seabed > water:
            found[i] = (lo + above[0] + 0.5) * bin_size_m
    offset = found - altitude_m
    ok = np.isfinite(offset)
    pct = np.percentile(offset[ok], [10, 50, 90]) if ok.any() else [float("nan")] * 3
    return {"first_return_m": found, "altitude_m": np.asarray(altitude_m, np.float64),
            "offset_m_p10": float(pct[0]), "offset_m_median": float(pct[1]), "offset_m_p90": float(pct[2]),
            "found_fraction": float(ok.mean())}


def range_flattened(image: np.ndarray, valid: np.ndarray, *, percentile: float | None = None) -> np.ndarray:
    """``image`` divided by its mean (or ``percentile``) over pings at each bin (valid pixels),
    float64; NaN elsewhere."""
    masked = np.where(valid, image.astype(np.float64), np.nan)
    counts = valid.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        if percentile is None:
            level = np.where(counts > 0, np.nansum(masked, axis=0) / np.maximum(counts, 1), np.nan)
        else:
            level = np.full(image.shape[1], np.nan)
            some = counts > 0
            level[some] = np.nanpercentile(masked[:, some], percentile, axis=0)
        return masked / np.where(level > 0, level, np.nan)[None, :]


def homogeneous_windows(image: np.ndarray, altitude_m: np.ndarray, bin_size_m: float, valid: np.ndarray,
                        *, keep_fraction: float = 0.25) -> list[tuple[int, int]]:
    """(first ping, first bin) of the homogeneous seabed windows (module docstring)."""
    flat = range_flattened(image, valid)
    angle = grazing_deg(altitude_m, slant_range_m(image.shape[1], bin_size_m))
    candidates = []
    for p in range(0, image.shape[0] - WINDOW_PINGS + 1, WINDOW_PINGS):
        for b in range(0, image.shape[1] - WINDOW_BINS + 1, WINDOW_BINS // 2):
            w = flat[p:p + WINDOW_PINGS, b:b + WINDOW_BINS]
            g = angle[p:p + WINDOW_PINGS, b:b + WINDOW_BINS]
            if not np.all(np.isfinite(w)) or not (WINDOW_GRAZING_DEG[0] <= np.nanmin(g)
                                                  and np.nanmax(g) <= WINDOW_GRAZING_DEG[1]):
                continue
            # judged on the even pings only: the statistics use the odd ones (``_window``), so the
            # choice does not favour windows whose own speckle happened to be weak
            blocks = w[0::2].reshape(WINDOW_PINGS // 8, 4, WINDOW_BINS // 8, 8).mean(axis=(1, 3))
            candidates.append((float(blocks.std() / max(blocks.mean(), 1e-12)), p, b))
    candidates.sort()
    keep = max(1, int(round(keep_fraction * len(candidates)))) if candidates else 0
    return [(p, b) for _, p, b in candidates[:keep]]


def intensity_statistics(image: np.ndarray, windows: list[tuple[int, int]]) -> dict:
    """Contrast, normalised second moment and K shape of the windows (each over its own mean)."""
    if not windows:
        return {"windows": 0, "contrast": None, "m2": None, "k_shape": None}
    values = np.concatenate([_window(image, w).ravel() / max(_window(image, w).mean(), 1e-30) for w in windows])
    m2 = float(np.mean(values ** 2))
    excess = m2 / (1.0 + 1.0 / LOOKS) - 1.0
    return {"windows": len(windows), "contrast": float(values.std()), "m2": m2,
            "k_shape": float(1.0 / excess) if excess > 0 else None,
            "histogram_edges": np.linspace(0, 4, 41).tolist(),
            "histogram": np.histogram(values, bins=np.linspace(0, 4, 41), density=True)[0].tolist()}


def _window(image: np.ndarray, at: tuple[int, int]) -> np.ndarray:
    """The odd pings of the window at ``at`` (the even ones chose it), float64 [pings / 2, bins]."""
    p, b = at
    return image[p + 1:p + WINDOW_PINGS:2, b:b + WINDOW_BINS].astype(np.float64)


def _e_fold(acf: np.ndarray, step_m: float) -> float | None:
    below = np.nonzero(acf < E_FOLD)[0]
    if not below.size:
        return None
    k = int(below[0])
    if k == 0:
        return 0.0
    frac = (acf[k - 1] - E_FOLD) / (acf[k - 1] - acf[k])
    return float((k - 1 + frac) * step_m)


def autocorrelation(windows_data: list[np.ndarray], axis: int, max_lag: int = 16) -> np.ndarray:
    """Mean normalised autocorrelation of mean-removed windows along ``axis``, lags 0..max_lag."""
    acf = np.zeros(max_lag + 1)
    for w in windows_data:
        d = w - w.mean()
        var = float(np.mean(d * d))
        if var <= 0:
            continue
        for lag in range(max_lag + 1):
            a = d.take(range(0, d.shape[axis] - lag), axis=axis)
            b = d.take(range(lag, d.shape[axis]), axis=axis)
            acf[lag] += float(np.mean(a * b)) / var
    return acf / max(1, len(windows_data))


def correlation_lengths(image: np.ndarray, windows: list[tuple[int, int]], ping_spacing_m: float,
                        bin_size_m: float) -> dict:
    """Along- and across-track 1/e correlation lengths [m] and the autocorrelations (lags in m)."""
    data = [image[p:p + WINDOW_PINGS, b:b + WINDOW_BINS].astype(np.float64) for p, b in windows]
    along, across = autocorrelation(data, 0), autocorrelation(data, 1)
    return {"along_m": _e_fold(along, ping_spacing_m) if data else None,
            "across_m": _e_fold(across, bin_size_m) if data else None,
            "along_acf": along.tolist(), "across_acf": across.tolist(),
            "along_lag_m": (np.arange(len(along)) * ping_spacing_m).tolist(),
            "across_lag_m": (np.arange(len(across)) * bin_size_m).tolist()}


def shadow_contrast(image: np.ndarray, valid: np.ndarray) -> dict:
    """Shadow-to-seabed contrast [dB] and the shadow fraction of the valid pixels (module docstring)."""
    flat = range_flattened(image, valid, percentile=SHADOW_REFERENCE_PERCENTILE)
    filled = np.where(np.isfinite(flat), flat, 0.0)
    weight = np.isfinite(flat).astype(np.float64)
    k = SHADOW_SMOOTH
    box = lambda a: _box(a, k)  # noqa: E731
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = box(filled) / box(weight)
    ok = valid & np.isfinite(smooth)
    if not ok.any():
        return {"contrast_db": None, "shadow_fraction": 0.0}
    level = np.median(smooth[ok])
    sigma = 1.4826 * np.median(np.abs(smooth[ok] - level))
    shadow = ok & (smooth < level - SHADOW_SIGMAS * sigma)
    rest = ok & ~shadow
    fraction = float(shadow.sum() / ok.sum())
    if shadow.sum() < 100 or not rest.any():
        return {"contrast_db": None, "separation_sigmas": None, "shadow_fraction": fraction}
    ratio = float(flat[shadow].mean() / flat[rest].mean())
    separation = float((smooth[rest].mean() - smooth[shadow].mean()) / smooth[rest].std())
    return {"contrast_db": 10.0 * math.log10(max(ratio, 1e-12)), "separation_sigmas": separation,
            "shadow_fraction": fraction}


def _box(a: np.ndarray, k: int) -> np.ndarray:
    """k x k running sum (same shape, zero padded)."""
    h = k // 2
    c = np.cumsum(np.cumsum(np.pad(a, ((h + 1, h), (h + 1, h))), axis=0), axis=1)
    return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]


def line_statistics(line, bin_size_m: float) -> dict:
    """Every statistic of one line (a ``swath_store.StoredLine``), per side."""
    along = np.asarray(line.nav["along_m"], np.float64)
    ping_spacing_m = float(np.median(np.diff(along))) if len(along) > 1 else float("nan")
    altitude = np.asarray(line.nav["altitude_m"], np.float64)
    out = {"pings": int(line.port.shape[0]), "bins": int(line.port.shape[1]), "bin_size_m": bin_size_m,
           "ping_spacing_m": ping_spacing_m, "altitude_m_median": float(np.median(altitude)), "sides": {}}
    for side in ("port", "starboard"):
        image = np.asarray(getattr(line, side), np.float64)
        valid = getattr(line, f"labels_{side}") != 3
        windows = homogeneous_windows(image, altitude, bin_size_m, valid)
        returns = first_returns(image, altitude, bin_size_m)
        out["sides"][side] = {
            "grazing": grazing_profile(image, altitude, bin_size_m, valid),
            "first_return": {k: v for k, v in returns.items() if not isinstance(v, np.ndarray)},
            "intensity": intensity_statistics(image, windows),
            "correlation": correlation_lengths(image, windows, ping_spacing_m, bin_size_m),
            "shadow": shadow_contrast(image, valid),
            "quantisation": {"distinct_values": int(np.unique(image[valid]).size) if valid.any() else 0},
        }
        out["sides"][side]["_first_return_series"] = returns
    return out
