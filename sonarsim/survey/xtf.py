"""XTF (eXtended Triton Format) export of a survey line: the side scan exchange format.

A file holds one line: a 1024-byte file header describing two side scan channels (port, then
starboard; slant-range, unipolar 2-byte samples), then one sonar ping packet per ping: the
256-byte ping header (time, ping number, sound velocity, sensor position, altitude, attitude,
heading, speed), and for each channel a 64-byte channel header (slant range, seconds per ping,
sample count, weight) followed by its samples. Packets are padded to a multiple of 64 bytes.

Conventions, as the format's readers expect them:

- Positions (ship and sensor alike: the sonar is the vehicle) are WGS 84 longitude in
  ``SensorXcoordinate`` and latitude in ``SensorYcoordinate`` [deg] (``NavUnits`` 3, the default),
  or UTM easting and northing [m] in the zone of the survey's origin (``NavUnits`` 0,
  ``nav_units="utm"``); ``ProjectionType`` names the UTM CRS ("EPSG:32619") and ``SpheriodType``
  "WGS84" either way.
- ``SensorHeading`` in degrees clockwise from north; ``SensorRoll`` positive to starboard,
  ``SensorPitch`` positive nose up [deg]; ``SensorPrimaryAltitude`` the height from bottom [m].
- ``SoundVelocity`` is half the speed of sound (750 m/s for 1500 m/s), the one-way convention;
  ``SensorSpeed`` and ``ShipSpeed`` are in knots; the time fields are UTC from ``EPOCH``.
- Port samples run from far range to nadir (so that port next to starboard reads as the usual
  display, nadir in the middle); starboard samples from nadir outward.
- Samples are 4-byte IEEE floats (``SampleFormat`` 5, the default), the linear intensity itself,
  with ``Weight`` 0: every reader gets the intensities exactly, ``pyxtf.concatenate_channel(...,
  weighted=True)`` included. ``sample_format="uint16"`` writes 2-byte unsigned samples instead,
  with the format's meaning of ``Weight``: intensity = ``sample * 2**-Weight``, one ``Weight`` per
  file and side, the largest that keeps the line's brightest sample below 65536. (pyxtf 1.5's
  ``weighted=True`` casts the product back to uint16, which truncates it: read uint16 files with
  ``weighted=False`` and apply ``2**-Weight`` in floating point.)

The layout follows the published format description (Triton Imaging, rev. 35 and later) as the
open-source reader ``pyxtf`` reads it; this writer is our own (``struct`` and numpy).
"""

from __future__ import annotations

import datetime
import math
import os
import struct
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.survey.spec import EPOCH, SOUND_SPEED_MPS

SAMPLE_FORMATS = {"float32": (4, 5, "<f4"), "uint16": (2, 3, "<u2")}
"""Name -> (bytes per sample, XTF SampleFormat code, numpy dtype); the first is the default."""
NAV_UNITS = {"latlon": 3, "utm": 0}
"""Name -> XTF NavUnits code of the position fields; the first is the default."""
KNOTS_PER_MPS = 1.0 / 0.514444

_FILE_HEADER = (
    ("FileFormat", "B"), ("SystemType", "B"), ("RecordingProgramName", "8s"), ("RecordingProgramVersion", "8s"),
    ("SonarName", "16s"), ("SonarType", "H"), ("NoteString", "64s"), ("ThisFileName", "64s"), ("NavUnits", "H"),
    ("NumberOfSonarChannels", "H"), ("NumberOfBathymetryChannels", "H"), ("NumberOfSnippetChannels", "B"),
    ("NumberOfForwardLookArrays", "B"), ("NumberOfEchoStrengthChannels", "H"), ("NumberOfInterferometryChannels", "B"),
    ("Reserved1", "B"), ("Reserved2", "H"), ("ReferencePointHeight", "f"), ("ProjectionType", "12s"),
    ("SpheriodType", "10s"), ("NavigationLatency", "i"), ("OriginY", "f"), ("OriginX", "f"), ("NavOffsetY", "f"),
    ("NavOffsetX", "f"), ("NavOffsetZ", "f"), ("NavOffsetYaw", "f"), ("MRUOffsetY", "f"), ("MRUOffsetX", "f"),
    ("MRUOffsetZ", "f"), ("MRUOffsetYaw", "f"), ("MRUOffsetPitch", "f"), ("MRUOffsetRoll", "f"),
)
_CHAN_INFO = (
    ("TypeOfChannel", "B"), ("SubChannelNumber", "B"), ("CorrectionFlags", "H"), ("UniPolar", "H"),
    ("BytesPerSample", "H"), ("Reserved", "I"), ("ChannelName", "16s"), ("VoltScale", "f"), ("Frequency", "f"),
    ("HorizBeamAngle", "f"), ("TiltAngle", "f"), ("BeamWidth", "f"), ("OffsetX", "f"), ("OffsetY", "f"),
    ("OffsetZ", "f"), ("OffsetYaw", "f"), ("OffsetPitch", "f"), ("OffsetRoll", "f"), ("BeamsPerArray", "H"),
    ("SampleFormat", "B"), ("ReservedArea2", "53s"),
)
_PING_HEADER = (
    ("MagicNumber", "H"), ("HeaderType", "B"), ("SubChannelNumber", "B"), ("NumChansToFollow", "H"),
    ("Reserved1", "4s"), ("NumBytesThisRecord", "I"), ("Year", "H"), ("Month", "B"), ("Day", "B"), ("Hour", "B"),
    ("Minute", "B"), ("Second", "B"), ("HSeconds", "B"), ("JulianDay", "H"), ("EventNumber", "I"),
    ("PingNumber", "I"), ("SoundVelocity", "f"), ("OceanTide", "f"), ("Reserved2", "I"),
    *((name, "f") for name in ("ConductivityFreq", "TemperatureFreq", "PressureFreq", "PressureTemp", "Conductivity",
                               "WaterTemperature", "Pressure", "ComputedSoundVelocity", "MagX", "MagY", "MagZ",
                               "AuxVal1", "AuxVal2", "AuxVal3", "AuxVal4", "AuxVal5", "AuxVal6", "SpeedLog",
                               "Turbidity", "ShipSpeed", "ShipGyro")),
    ("ShipYcoordinate", "d"), ("ShipXcoordinate", "d"), ("ShipAltitude", "H"), ("ShipDepth", "H"),
    ("FixTimeHour", "B"), ("FixTimeMinute", "B"), ("FixTimeSecond", "B"), ("FixTimeHsecond", "B"),
    ("SensorSpeed", "f"), ("KP", "f"), ("SensorYcoordinate", "d"), ("SensorXcoordinate", "d"), ("SonarStatus", "H"),
    ("RangeToFish", "H"), ("BearingToFish", "H"), ("CableOut", "H"), ("Layback", "f"), ("CableTension", "f"),
    ("SensorDepth", "f"), ("SensorPrimaryAltitude", "f"), ("SensorAuxAltitude", "f"), ("SensorPitch", "f"),
    ("SensorRoll", "f"), ("SensorHeading", "f"), ("Heave", "f"), ("Yaw", "f"), ("AttitudeTimeTag", "I"),
    ("DOT", "f"), ("NavFixMilliseconds", "I"), ("ComputerClockHour", "B"), ("ComputerClockMinute", "B"),
    ("ComputerClockSecond", "B"), ("ComputerClockHsec", "B"), ("FishPositionDeltaX", "h"),
    ("FishPositionDeltaY", "h"), ("FishPositionErrorCode", "B"), ("OptionalOffset", "I"),
    ("CableOutHundredths", "B"), ("ReservedSpace2", "6s"),
)
_PING_CHAN_HEADER = (
    ("ChannelNumber", "H"), ("DownsampleMethod", "H"), ("SlantRange", "f"), ("GroundRange", "f"), ("TimeDelay", "f"),
    ("TimeDuration", "f"), ("SecondsPerPing", "f"), ("ProcessingFlags", "H"), ("Frequency", "H"),
    ("InitialGainCode", "H"), ("GainCode", "H"), ("BandWidth", "H"), ("ContactNumber", "I"),
    ("ContactClassification", "H"), ("ContactSubNumber", "B"), ("ContactType", "B"), ("NumSamples", "I"),
    ("MillivoltScale", "H"), ("ContactTimeOffTrack", "f"), ("ContactCloseNumber", "B"), ("Reserved2", "B"),
    ("FixedVSOP", "f"), ("Weight", "h"), ("ReservedSpace", "4s"),
)


class _Record:
    """A packed little-endian record: field names, one struct format, zeros where not given."""

    def __init__(self, fields, size: int):
        self.names = [name for name, _ in fields]
        self.struct = struct.Struct("<" + "".join(fmt for _, fmt in fields))
        self._defaults = [b"" if fmt.endswith("s") else 0 for _, fmt in fields]
        if self.struct.size != size:  # pragma: no cover - a layout mistake, caught at import
            raise AssertionError(f"XTF record is {self.struct.size} bytes, the format says {size}")

    def pack(self, **values) -> bytes:
        unknown = set(values) - set(self.names)
        if unknown:  # pragma: no cover - a programming mistake
            raise KeyError(f"unknown XTF fields {sorted(unknown)}")
        return self.struct.pack(*(values.get(name, default) for name, default in zip(self.names, self._defaults)))


FILE_HEADER = _Record(_FILE_HEADER, 256)
CHAN_INFO = _Record(_CHAN_INFO, 128)
PING_HEADER = _Record(_PING_HEADER, 256)
PING_CHAN_HEADER = _Record(_PING_CHAN_HEADER, 64)
MAX_CHANNELS_IN_HEADER = 6  # the 1024-byte header always has room for six ChanInfo records


def compass_heading_deg(heading_rad: np.ndarray) -> np.ndarray:
    """Heading counter-clockwise from east [rad] -> degrees clockwise from north in [0, 360)."""
    return np.mod(90.0 - np.degrees(heading_rad), 360.0)


def channel_weight(values: np.ndarray) -> int:
    """Largest Weight W (int16) with ``max(values) * 2**W < 65536``: samples are ``round(value * 2**W)``."""
    peak = float(np.max(values, initial=0.0))
    if not math.isfinite(peak) or peak <= 0.0:
        return 0
    return int(np.clip(math.floor(math.log2(65535.0 / peak)), -32768, 32767))


def _file_header(name: str, bins: int, bytes_per_sample: int, sample_format: int, config, *, nav_units: int,
                 epsg: int) -> bytes:
    # the survey physics in the note: 'legacy' keeps the first note, byte for byte
    version = getattr(config, "physics_version", "legacy")
    note = "simulated survey line (sonarsim swath)" if version == "legacy" else \
        f"simulated survey line (sonarsim swath, physics {version})"
    head = FILE_HEADER.pack(
        FileFormat=0x7B, SystemType=1, RecordingProgramName=b"sonarsim", RecordingProgramVersion=b"0.1",
        SonarName=b"sonarsim-sss", SonarType=0, NoteString=note.encode("ascii"),
        ThisFileName=name.encode("ascii", "replace")[:64], NavUnits=nav_units, NumberOfSonarChannels=2,
        ProjectionType=f"EPSG:{epsg}".encode("ascii"), SpheriodType=b"WGS84")
    common = dict(CorrectionFlags=1, UniPolar=1, BytesPerSample=bytes_per_sample, Reserved=bins,
                  Frequency=float(config.frequency_khz), HorizBeamAngle=float(config.beam_width_horizontal_deg),
                  TiltAngle=float(config.beam_tilt_deg), BeamWidth=float(config.beam_width_vertical_deg),
                  SampleFormat=sample_format)
    chans = [CHAN_INFO.pack(TypeOfChannel=1, SubChannelNumber=0, ChannelName=b"port", **common),
             CHAN_INFO.pack(TypeOfChannel=2, SubChannelNumber=1, ChannelName=b"starboard", **common)]
    chans += [CHAN_INFO.pack(Reserved=1024)] * (MAX_CHANNELS_IN_HEADER - 2)
    return head + b"".join(chans)


def _positions(nav: dict, nav_units: str) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) position fields of every ping: (longitude, latitude) [deg] or (easting, northing) [m]."""
    names = ("lon_deg", "lat_deg") if nav_units == "latlon" else ("easting_m", "northing_m")
    missing = [name for name in names if name not in nav]
    if missing:
        raise ConfigError(f"XTF navigation in {nav_units} needs nav fields {', '.join(missing)} "
                          "(read the line from a survey store with sonarsim.survey.store.read_line)")
    return np.asarray(nav[names[0]], np.float64), np.asarray(nav[names[1]], np.float64)


def write_xtf(path: str | os.PathLike, port: np.ndarray, starboard: np.ndarray, nav: dict, config, *, epsg: int,
              sample_format: str = "float32", nav_units: str = "latlon") -> Path:
    """Write one line as an XTF file, atomically.

    Args:
        path: the ``.xtf`` file.
        port, starboard: float [ping, bin] linear intensity, bin 0 at the sonar.
        nav: float64 [ping] arrays ``time_s, heading_rad, altitude_m, roll_rad, pitch_rad`` and
            ``lon_deg, lat_deg`` (``nav_units`` 'latlon') or ``easting_m, northing_m`` ('utm'), as
            ``swath_store.read_line`` gives them.
        config: the ``SwathConfig`` that made them (range, ping period, speed, beam).
        epsg: EPSG code of the UTM zone of the eastings and northings (the store's ``crs_epsg``).
        sample_format: 'float32' (4-byte IEEE floats, Weight 0) or 'uint16' (2-byte unsigned
            samples with a Weight).
        nav_units: 'latlon' (NavUnits 3, degrees) or 'utm' (NavUnits 0, metres).
    """
    from sonarsim.core.atomic import atomic_write

    if sample_format not in SAMPLE_FORMATS:
        raise ConfigError(f"sample_format must be one of {', '.join(SAMPLE_FORMATS)} (got {sample_format!r})")
    if nav_units not in NAV_UNITS:
        raise ConfigError(f"nav_units must be one of {', '.join(NAV_UNITS)} (got {nav_units!r})")
    port, starboard = np.asarray(port, np.float64), np.asarray(starboard, np.float64)
    if port.shape != starboard.shape or port.ndim != 2:
        raise ConfigError(f"port and starboard must be [ping, bin] of one shape (got {port.shape}, {starboard.shape})")
    pings, bins = port.shape
    nbytes, code, dtype = SAMPLE_FORMATS[sample_format]
    weights = [channel_weight(port), channel_weight(starboard)] if sample_format == "uint16" else [0, 0]
    heading_deg = compass_heading_deg(nav["heading_rad"])
    pos_x, pos_y = _positions(nav, nav_units)
    record = PING_HEADER.struct.size + 2 * (PING_CHAN_HEADER.struct.size + bins * nbytes)
    padded = -(-record // 64) * 64
    speed_kn = config.speed_mps * KNOTS_PER_MPS
    out = Path(path)

    def samples(values: np.ndarray, weight: int) -> np.ndarray:
        if sample_format == "float32":
            return values.astype(dtype)
        return np.clip(np.rint(values * 2.0 ** weight), 0, 65535).astype(dtype)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(_file_header(out.name, bins, nbytes, code, config, nav_units=NAV_UNITS[nav_units], epsg=epsg))
            for i in range(pings):
                when = EPOCH + datetime.timedelta(seconds=float(nav["time_s"][i]))
                f.write(PING_HEADER.pack(
                    MagicNumber=0xFACE, HeaderType=0, NumChansToFollow=2, NumBytesThisRecord=padded,
                    Year=when.year, Month=when.month, Day=when.day, Hour=when.hour, Minute=when.minute,
                    Second=when.second, HSeconds=min(99, when.microsecond // 10000),
                    JulianDay=when.timetuple().tm_yday, EventNumber=i, PingNumber=i,
                    SoundVelocity=SOUND_SPEED_MPS / 2.0, ShipSpeed=speed_kn, ShipGyro=heading_deg[i],
                    ShipYcoordinate=pos_y[i], ShipXcoordinate=pos_x[i], SensorSpeed=speed_kn,
                    SensorYcoordinate=pos_y[i], SensorXcoordinate=pos_x[i],
                    SensorPrimaryAltitude=nav["altitude_m"][i], SensorPitch=math.degrees(nav["pitch_rad"][i]),
                    SensorRoll=math.degrees(nav["roll_rad"][i]), SensorHeading=heading_deg[i],
                    NavFixMilliseconds=int(round(float(nav["time_s"][i]) * 1000.0)) % (2**32)))
                # port far range first (display order), starboard nadir first
                for channel, (values, weight) in enumerate(((port[i, ::-1], weights[0]), (starboard[i], weights[1]))):
                    f.write(PING_CHAN_HEADER.pack(
                        ChannelNumber=channel, SlantRange=float(config.range_m), TimeDelay=0.0,
                        TimeDuration=float(config.ping_period_s), SecondsPerPing=float(config.ping_period_s),
                        Frequency=int(round(config.frequency_khz)), NumSamples=bins, Weight=weight))
                    f.write(samples(values, weight).tobytes())
                f.write(b"\0" * (padded - record))

    return atomic_write(out, write)
