"""XTF side scan files into a survey store, through pyxtf (the optional extra ``real``).

The first port channel (``TypeOfChannel`` 1) and the first starboard channel (2) of the file
header are read from every sonar packet (``pyxtf.XTFHeaderType.sonar``):

- samples: floating point formats as stored; integer formats as ``sample * 2**-Weight``, the
  format's definition, computed in float64 (pyxtf's ``weighted=True`` truncates it back to the
  integer type); port samples are stored far range first in XTF and reversed here, so bin 0 is
  at the sonar on both sides;
- slant range per sample: the port channel header's ``SlantRange / NumSamples`` (a file whose
  pings change it is refused); pings with fewer samples are padded, as no data;
- positions: ``SensorXcoordinate``/``SensorYcoordinate`` as longitude/latitude (``NavUnits`` 3)
  or as easting/northing in the CRS of ``ProjectionType`` ("EPSG:N"; NavUnits 0);
- heading (degrees clockwise from north), roll, pitch, altitude (``SensorPrimaryAltitude``),
  speed (``SensorSpeed``, knots) and the ping's time (``get_time``, 10 ms resolution where the
  file has no finer time).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.survey.spec import EPOCH

MPS_PER_KNOT = 0.514444
_FLOAT_FORMATS = {5, 8}
"""XTF SampleFormat codes of IEEE floats (4 and 8 bytes)."""


def _pyxtf():
    try:
        import pyxtf
    except ImportError:
        raise ConfigError("reading XTF needs pyxtf: pip install 'sonarsim[real]'") from None
    return pyxtf


def _channel_indices(header, path) -> tuple[int, int]:
    types = [int(c.TypeOfChannel) for c in header.sonar_info[: header.NumberOfSonarChannels]]
    if 1 not in types or 2 not in types:
        raise DatasetError(f"{path}: an XTF side scan file needs a port (TypeOfChannel 1) and a starboard (2) "
                           f"channel; its sonar channels are of types {types}")
    return types.index(1), types.index(2)


def _lonlat(header, x: np.ndarray, y: np.ndarray, path) -> tuple[np.ndarray, np.ndarray]:
    if int(header.NavUnits) == 3:
        return x, y
    projection = bytes(header.ProjectionType).split(b"\0")[0].decode("ascii", "replace").strip()
    if not projection.upper().startswith("EPSG:"):
        raise DatasetError(f"{path}: NavUnits {int(header.NavUnits)} (projected positions) with ProjectionType "
                           f"{projection!r}: this reader needs ProjectionType EPSG:N to place them")
    import pyproj

    transformer = pyproj.Transformer.from_crs(projection.upper(), "EPSG:4326", always_xy=True)
    lon, lat = transformer.transform(x, y)
    return np.asarray(lon, np.float64), np.asarray(lat, np.float64)


def _samples(pings, channel: int, header_channel, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 [ping, bins] intensities of one channel, and the samples each ping holds."""
    out = np.zeros((len(pings), bins), np.float32)
    counts = np.zeros(len(pings), np.int64)
    floats = int(header_channel.SampleFormat) in _FLOAT_FORMATS
    for i, ping in enumerate(pings):
        data = np.asarray(ping.data[channel], np.float64)
        if not floats:
            data = data * 2.0 ** -int(ping.ping_chan_headers[channel].Weight)
        counts[i] = len(data)
        out[i, : len(data)] = data
    return out, counts


def xtf_line(path: str | os.PathLike):
    """The file's side scan pings as one ``survey_import.ImportedLine``, its bin size [m] and a
    ``source`` record."""
    from sonarsim.real.survey_import import ImportedLine

    pyxtf = _pyxtf()
    try:
        header, packets = pyxtf.xtf_read(str(path))
    except Exception as exc:  # pyxtf reports a damaged file with whatever its parser hit
        raise DatasetError(f"{path}: not a readable XTF file ({type(exc).__name__}: {exc})") from None
    pings = packets.get(pyxtf.XTFHeaderType.sonar, [])
    if len(pings) < 2:
        raise DatasetError(f"{path}: {len(pings)} sonar ping(s); a line needs two or more")
    port_i, star_i = _channel_indices(header, path)
    headers = [p.ping_chan_headers[port_i] for p in pings]
    if any(float(h.SlantRange) <= 0 or int(h.NumSamples) <= 0 for h in headers):
        raise DatasetError(f"{path}: a ping's port channel has no SlantRange or NumSamples: no slant range per sample")
    per_sample_m = np.array([float(h.SlantRange) / int(h.NumSamples) for h in headers])
    if np.ptp(per_sample_m) > 1e-6 * per_sample_m[0]:
        raise DatasetError(f"{path}: the pings change the slant range per sample ({per_sample_m.min():g} to "
                           f"{per_sample_m.max():g} m): import one setting at a time")
    bins = max(max(len(p.data[port_i]), len(p.data[star_i])) for p in pings)
    port, port_n = _samples(pings, port_i, header.sonar_info[port_i], bins)
    starboard, star_n = _samples(pings, star_i, header.sonar_info[star_i], bins)
    port = np.stack([np.concatenate([row[:n][::-1], row[n:]]) for row, n in zip(port, port_n)])
    field = lambda name: np.array([float(getattr(p, name)) for p in pings], np.float64)  # noqa: E731
    lon, lat = _lonlat(header, field("SensorXcoordinate"), field("SensorYcoordinate"), path)
    epoch = np.datetime64(EPOCH.replace(tzinfo=None), "us")
    time_s = np.array([(p.get_time() - epoch) / np.timedelta64(1, "us") for p in pings], np.float64) / 1e6
    line = ImportedLine(port=port, starboard=starboard, valid_bins=np.minimum(port_n, star_n), lon_deg=lon,
                        lat_deg=lat, time_s=time_s, heading_rad=np.pi / 2 - np.radians(field("SensorHeading")),
                        altitude_m=field("SensorPrimaryAltitude"), speed_mps=field("SensorSpeed") * MPS_PER_KNOT,
                        roll_rad=np.radians(field("SensorRoll")), pitch_rad=np.radians(field("SensorPitch")))
    source = {"format": "xtf", "file": Path(path).name, "nav_units": int(header.NavUnits),
              "sample_format": int(header.sonar_info[port_i].SampleFormat), "pings": len(pings),
              "sonar_name": bytes(header.SonarName).split(b"\0")[0].decode("ascii", "replace"),
              "sample_units": "XTF sample * 2**-Weight (float formats as stored)",
              "processing": "as recorded: whatever gain and TVG the recording system applied"}
    return line, float(per_sample_m[0]), source


def import_xtf(path: str | os.PathLike, out: str | os.PathLike, *, provenance: dict | None = None) -> Path:
    """An XTF file into a new survey store at ``out`` (``survey_import.write_imported_survey``)."""
    from sonarsim.real.survey_import import write_imported_survey

    line, bin_size_m, source = xtf_line(path)
    return write_imported_survey(out, [line], bin_size_m=bin_size_m, source=source, provenance=provenance)
