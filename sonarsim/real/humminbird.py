"""Humminbird side imaging recordings: ``NAME.DAT`` beside a folder ``NAME/`` of ``B00N.SON`` and ``.IDX``.

Our own reader of the format as pingverter 2.1.7 (``pingverter.humminbird_class``) reads it:

- ``NAME.DAT`` (64 bytes, big-endian; the 1199/Helix layout): byte 1 the water code (0 fresh,
  1 deep salt, 2 shallow salt), uint32 at 20 the recording's start in Unix seconds, int32 at 24
  and 28 its easting and northing in Humminbird's units (below), 10 bytes at 32 the recording's
  name, uint32 at 44 the number of records and at 48 the recording's length [ms].
- ``B00N.SON``: one record per ping, a header then the samples. The header starts with the
  four bytes ``C0 DE AB 21`` and ends with ``21``; between them, tagged fields: a tag byte, then
  a big-endian value of 4 bytes for tags >= 128 and of 1 byte below. Tags: 128 record number,
  129 time since the start [ms], 130 easting, 131 northing (int32), 132 GPS flag (uint16) and
  heading [0.1 deg, clockwise from north] (uint16), 133 GPS flag and speed [0.1 m/s], 135 depth
  under the transducer [0.1 m], 80 beam (0, 1 down imaging, 2 side imaging port, 3 starboard),
  146 frequency [Hz], 86 and 87 easting and northing error [cm], 160 the number of samples that
  follow the header. Samples are unsigned 8-bit, from the transducer outward.
- ``B00N.IDX``: per ping, big-endian uint32 time [ms] and uint32 byte offset of its record in
  the ``.SON``.

Easting and northing are Humminbird's spherical Mercator-like units on a sphere of radius
``R = 6378388 m`` (the International 1924 semi-major axis): longitude = easting / R [rad];
latitude = atan(tan(2 atan(exp(northing / R)) - pi / 2) * 1.0067642927) [rad] (the spherical
latitude turned into a geodetic one by the ellipsoid's (a / b)^2).

Slant range of a sample: pingverter's pixel size, ``1 / ((pi / 2) / asin(c / (L f)))`` with the
transducer length ``L = 0.108 m``, the beam's frequency ``f`` and the sound speed ``c`` of the
water type at a temperature (Coppens' simplified equation), so ``range = samples * pixel``.
"""

from __future__ import annotations

import datetime
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.errors import DatasetError

HEAD_START = b"\xc0\xde\xab\x21"
HEAD_END = 0x21
EARTH_RADIUS_M = 6378388.0
"""Radius of the sphere of Humminbird's easting/northing [m] (International 1924 semi-major axis)."""
LATITUDE_FACTOR = 1.0067642927
"""(a / b)^2 of the International 1924 ellipsoid: spherical to geodetic latitude (tan)."""
TRANSDUCER_LENGTH_M = 0.108
"""Side imaging transducer length of pingverter's pixel size [m]."""
SIDE_BEAMS = {"port": 2, "starboard": 3}
"""Beam numbers of the side imaging channels (files ``B002.SON`` and ``B003.SON``)."""
WATER_SALINITY_PSU = {"fresh": 1.0, "deep salt": 35.0, "shallow salt": 30.0}
_DAT_WATER = {0: "fresh", 1: "deep salt", 2: "shallow salt"}
_TAGS = {128: "record_num", 129: "time_ms", 130: "easting", 131: "northing", 132: "heading", 133: "speed",
         135: "depth", 80: "beam", 146: "frequency_hz", 86: "e_err_cm", 87: "n_err_cm", 160: "sample_count"}
_SIGNED = {"easting", "northing"}
_LOW_HALF = {"heading", "speed"}
"""Tags whose 4 bytes are two uint16: a GPS flag, then the value."""


@dataclass(frozen=True)
class HumminbirdDat:
    """The recording's ``.DAT`` fields."""

    water_type: str
    """'fresh', 'deep salt' or 'shallow salt'."""
    unix_time_s: int
    """Start of the recording [s since 1970-01-01 UTC]."""
    easting: int
    """Start position, Humminbird units."""
    northing: int
    name: str
    """Recording name stored in the file."""
    record_count: int
    length_ms: int


@dataclass
class HumminbirdChannel:
    """One beam's pings (``B00N.SON``): header fields per ping, and the samples."""

    fields: dict[str, np.ndarray]
    """Tag name -> int64 [ping] (``record_num``, ``time_ms``, ``easting``, ``northing``, ``heading``
    [0.1 deg], ``speed`` [0.1 m/s], ``depth`` [0.1 m], ``beam``, ``frequency_hz``, ``sample_count``...)."""
    offsets: np.ndarray
    """Byte offset of each ping's record [ping] int64."""
    header_bytes: int
    samples: np.ndarray
    """uint8 [ping, max samples] (zero-padded where a ping has fewer)."""


def sound_speed_mps(temperature_c: float, salinity_psu: float) -> float:
    """Coppens' simplified sound speed [m/s] at the surface, as pingverter computes it."""
    t = temperature_c / 10.0
    return 1449.05 + 45.7 * t - 5.21 * t ** 2 + 0.23 * t ** 3 + (1.333 - 0.126 * t + 0.009 * t ** 2) * (salinity_psu - 35)


def pixel_size_m(frequency_khz: float, sound_speed: float) -> float:
    """Slant range per sample [m] (pingverter's pixel size; module docstring)."""
    theta_3db_rad = math.asin(sound_speed / (TRANSDUCER_LENGTH_M * frequency_khz * 1000.0))
    return theta_3db_rad / (math.pi / 2.0)


def lonlat_from_humminbird(easting, northing) -> tuple[np.ndarray, np.ndarray]:
    """WGS 84 (longitude, latitude) [deg] of Humminbird easting/northing (module docstring)."""
    e = np.asarray(easting, np.float64)
    n = np.asarray(northing, np.float64)
    lon = np.degrees(e / EARTH_RADIUS_M)
    lat = np.degrees(np.arctan(np.tan(2.0 * np.arctan(np.exp(n / EARTH_RADIUS_M)) - np.pi / 2.0) * LATITUDE_FACTOR))
    return lon, lat


def read_dat(path: str | os.PathLike) -> HumminbirdDat:
    """The ``.DAT`` file's fields; DatasetError for a file of another layout."""
    data = Path(path).read_bytes()
    if len(data) != 64:
        raise DatasetError(f"{path}: a Humminbird .DAT of {len(data)} bytes; this reader reads the 64-byte layout "
                           "(1199, Helix) only")
    be = lambda at, fmt=">u4": int(np.frombuffer(data, fmt, 1, at)[0])  # noqa: E731
    code = data[1]
    if code not in _DAT_WATER:
        raise DatasetError(f"{path}: unknown water code {code} (0 fresh, 1 deep salt, 2 shallow salt)")
    return HumminbirdDat(water_type=_DAT_WATER[code], unix_time_s=be(20), easting=be(24, ">i4"),
                         northing=be(28, ">i4"), name=data[32:42].split(b"\0")[0].decode("ascii", "replace"),
                         record_count=be(44), length_ms=be(48))


def _header_layout(son: bytes, path) -> tuple[list[tuple[str, int, int]], int]:
    """[(field, byte offset, size)] of the first record's header, and its length in bytes."""
    if son[:4] != HEAD_START:
        raise DatasetError(f"{path}: not a Humminbird .SON (no record start C0 DE AB 21)")
    layout, at = [], 4
    while at < min(len(son), 256):
        tag = son[at]
        if tag == HEAD_END and layout and layout[-1][0] == "sample_count":
            return layout, at + 1
        size = 4 if tag >= 128 else 1
        layout.append((_TAGS.get(tag, f"tag_{tag}"), at + 1, size))
        at += 1 + size
    raise DatasetError(f"{path}: no end of the first record's header (tag 160, then 21) in its first 256 bytes")


def _field(son: bytes, offsets: np.ndarray, at: int, size: int, name: str) -> np.ndarray:
    if size == 1:
        return np.frombuffer(son, np.uint8)[offsets + at].astype(np.int64)
    b = np.frombuffer(son, np.uint8)[offsets[:, None] + at + np.arange(4)].astype(np.int64)
    if name in _LOW_HALF:
        return (b[:, 2] << 8) | b[:, 3]
    value = (b[:, 0] << 24) | (b[:, 1] << 16) | (b[:, 2] << 8) | b[:, 3]
    return np.where(value >= 2 ** 31, value - 2 ** 32, value) if name in _SIGNED else value


def read_son(path: str | os.PathLike) -> HumminbirdChannel:
    """Every ping of one ``.SON`` file, walked record by record (each header's sample count gives
    the next record's offset); DatasetError where a record does not start where it should."""
    son = Path(path).read_bytes()
    layout, header_bytes = _header_layout(son, path)
    count_at = dict((n, a) for n, a, _ in layout)["sample_count"]
    offsets, at = [], 0
    while at + header_bytes <= len(son):
        if son[at:at + 4] != HEAD_START or son[at + header_bytes - 1] != HEAD_END:
            raise DatasetError(f"{path}: record {len(offsets)} at byte {at} does not start with C0 DE AB 21 or "
                               f"its {header_bytes}-byte header does not end with 21")
        offsets.append(at)
        at += header_bytes + int.from_bytes(son[at + count_at:at + count_at + 4], "big")
    offsets = np.array(offsets, np.int64)
    fields = {name: _field(son, offsets, a, size, name) for name, a, size in layout}
    counts = fields["sample_count"]
    if at > len(son):
        raise DatasetError(f"{path}: its last record is cut short ({int(counts[-1])} samples announced)")
    samples = np.zeros((len(offsets), int(counts.max()) if len(offsets) else 0), np.uint8)
    raw = np.frombuffer(son, np.uint8)
    for i, (start, n) in enumerate(zip(offsets + header_bytes, counts)):
        samples[i, :n] = raw[start:start + n]
    return HumminbirdChannel(fields=fields, offsets=offsets, header_bytes=header_bytes, samples=samples)


def read_idx(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(time [ms], byte offset) int64 [ping] of an ``.IDX`` file."""
    raw = np.frombuffer(Path(path).read_bytes(), ">u4")
    if raw.size % 2:
        raise DatasetError(f"{path}: an .IDX holds pairs of 4-byte values; it has {raw.size * 4} bytes")
    pairs = raw.reshape(-1, 2).astype(np.int64)
    return pairs[:, 0], pairs[:, 1]


def recording_folder(dat_path: str | os.PathLike) -> Path:
    """The folder of a ``.DAT``'s beam files (its name without ``.DAT``)."""
    dat = Path(dat_path)
    return dat.with_suffix("")


@dataclass
class HumminbirdRecording:
    """The side imaging channels of one recording, pings matched by record number."""

    dat: HumminbirdDat
    port: HumminbirdChannel
    starboard: HumminbirdChannel

    def start_time(self) -> datetime.datetime:
        return datetime.datetime.fromtimestamp(self.dat.unix_time_s, tz=datetime.timezone.utc)


def read_recording(dat_path: str | os.PathLike) -> HumminbirdRecording:
    """A recording's ``.DAT`` and its side imaging beams (``B002`` port, ``B003`` starboard), each
    checked against its ``.IDX``; DatasetError naming the missing or inconsistent file."""
    dat_path = Path(dat_path)
    if not dat_path.is_file():
        raise DatasetError(f"{dat_path}: no such Humminbird .DAT file")
    folder = recording_folder(dat_path)
    channels = {}
    for side, beam in SIDE_BEAMS.items():
        son, idx = folder / f"B{beam:03d}.SON", folder / f"B{beam:03d}.IDX"
        if not son.is_file():
            raise DatasetError(f"{dat_path}: no {side} side imaging file {son} (a recording keeps B002.SON and "
                               f"B003.SON in the folder {folder.name}/ beside the .DAT)")
        channel = read_son(son)
        if idx.is_file():
            times, offsets = read_idx(idx)
            if not (np.array_equal(offsets, channel.offsets) and np.array_equal(times, channel.fields["time_ms"])):
                raise DatasetError(f"{idx}: its ping offsets or times disagree with {son}'s records")
        if not np.all(channel.fields["beam"] == beam):
            raise DatasetError(f"{son}: holds pings of beam(s) {sorted(set(channel.fields['beam'].tolist()))}, "
                               f"not beam {beam}")
        channels[side] = channel
    return HumminbirdRecording(read_dat(dat_path), channels["port"], channels["starboard"])


def imported_line(recording: HumminbirdRecording, *, temperature_c: float = 10.0):
    """The recording's side imaging pings as one ``survey_import.ImportedLine`` and its bin size [m].

    Pings of the two sides are paired in order (the unit records them alternately at one time);
    navigation is the port record's. Args: temperature_c: water temperature of the sound speed
    (pingverter's default, 10 C)."""
    from sonarsim.real.survey_import import ImportedLine
    from sonarsim.survey.spec import EPOCH

    port, starboard = recording.port, recording.starboard
    if len(port.offsets) != len(starboard.offsets) or not np.array_equal(port.fields["time_ms"],
                                                                       starboard.fields["time_ms"]):
        raise DatasetError(f"the recording's port and starboard files hold {len(port.offsets)} and "
                           f"{len(starboard.offsets)} pings at different times: they cannot be paired")
    frequencies = set(port.fields["frequency_hz"].tolist())
    if len(frequencies) != 1:
        raise DatasetError(f"the side imaging pings change frequency ({sorted(frequencies)} Hz): not read")
    bin_size_m = pixel_size_m(frequencies.pop() / 1000.0,
                              sound_speed_mps(temperature_c, WATER_SALINITY_PSU[recording.dat.water_type]))
    bins = max(port.samples.shape[1], starboard.samples.shape[1])
    pad = lambda s: np.pad(s, ((0, 0), (0, bins - s.shape[1]))).astype(np.float32)  # noqa: E731
    f = port.fields
    lon, lat = lonlat_from_humminbird(f["easting"], f["northing"])
    time_s = recording.dat.unix_time_s + f["time_ms"] / 1000.0 - EPOCH.timestamp()
    return ImportedLine(
        port=pad(port.samples), starboard=pad(starboard.samples),
        valid_bins=np.minimum(f["sample_count"], starboard.fields["sample_count"]),
        lon_deg=lon, lat_deg=lat, time_s=time_s.astype(np.float64),
        heading_rad=np.pi / 2 - np.radians(f["heading"] / 10.0), altitude_m=f["depth"] / 10.0,
        speed_mps=f["speed"] / 10.0), bin_size_m


def source_record(dat_path, recording: HumminbirdRecording, bin_size_m: float, temperature_c: float) -> dict:
    """The store's ``source`` attribute of an imported Humminbird recording."""
    d = recording.dat
    return {"format": "humminbird", "file": Path(dat_path).name, "name": d.name, "water_type": d.water_type,
            "start_unix_s": d.unix_time_s, "pings_per_side": int(len(recording.port.offsets)),
            "frequency_khz": float(recording.port.fields["frequency_hz"][0]) / 1000.0,
            "temperature_c": temperature_c, "bin_size_m": bin_size_m,
            "sample_units": "8-bit sample value 0-255 as recorded",
            "processing": "the unit's own gain and TVG (not documented); the reader applies none",
            "altitude": "depth under the transducer from the unit's bottom tracking"}
