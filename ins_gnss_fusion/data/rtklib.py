"""Reader of RTKLIB ``.pos`` solution files.

The files are those of rnx2rtkp, rtkpost, rtknavi and the demo5 fork.

Format
------
Comment lines start with ``%``; the last comment line before the data names the columns,
for example (llh output with velocities, as written by demo5)::

    %  GPST   latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) sdne(m) sdeu(m)
       sdun(m) age(s) ratio vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun

The first header word is the time system (``GPST``, ``UTC``, ``JST``); the time takes two
fields in the data, either a calendar date and time (``2025/08/28 17:30:39.749``) or a GPS
week and time of week (``2374 322239.749``). Positions come as geodetic latitude and
longitude in degrees (``latitude(deg)``) or degrees, minutes, seconds (``latitude(d'")``,
three fields each) and ellipsoidal height, or as ECEF ``x-ecef(m) y-ecef(m) z-ecef(m)``.
Baseline outputs (``e-baseline(m)``...) need the base position and are refused.

Covariances
-----------
RTKLIB writes the diagonal as standard deviations and each off-diagonal term ``c`` as the
signed square root ``sign(c) * sqrt(|c|)``: ``c = sign(s) * s^2`` recovers it. For llh
output the terms are of the local ENU covariance, ``sdne, sdeu, sdun`` being the ``ne``,
``eu`` and ``un`` elements (``vu`` and ``sdu`` are *up*); for ECEF output ``sdxy, sdyz,
sdzx``. Both are returned here as NED covariances. Printed with 4 decimals, a matrix rebuilt
from them may be slightly indefinite; it is returned as written.

Time base
---------
``t`` is the calendar time in the file's own time system read as if it were a Unix time
(seconds since 1970-01-01 00:00:00 of that system, no leap seconds inside it): for GPST this
is GPS seconds since the GPS epoch plus 315964800 s. The walk_0827 IMU CSV's column 0 uses the
same count, so the two line up without conversion.
"""
import calendar
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ins_gnss_fusion.core.earth import ecef_to_llh, mat_ne

__all__ = ["PosSolution", "read_pos", "parse_pos", "cov_from_signed_sqrt", "GPS_EPOCH_UNIX"]

#: 1980-01-06 00:00:00 as a Unix-style count (s).
GPS_EPOCH_UNIX = 315964800.0
_WEEK = 604800.0
_TIME_SYSTEMS = ("GPST", "UTC", "JST", "GST", "BDT")
#: ENU index pairs of the llh cross terms sdne, sdeu, sdun.
_ENU_CROSS = ((1, 0), (0, 2), (2, 1))
#: ECEF index pairs of the xyz cross terms sdxy, sdyz, sdzx.
_XYZ_CROSS = ((0, 1), (1, 2), (2, 0))
#: NED = ENU axes permuted, up negated: vec_ned = _ENU_TO_NED @ vec_enu.
#: Other spellings of column names, to the ones used here.
_ALIASES = {"vx": "vx-ecef", "vy": "vy-ecef", "vz": "vz-ecef"}
_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class PosSolution:
    """One ``.pos`` file, ``n`` epochs.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Epoch times, s, in ``time_system`` as a Unix-style count (module docstring).
    llh : ndarray, shape (n, 3)
        Latitude, longitude (rad), ellipsoidal height (m).
    quality : ndarray of int, shape (n,)
        RTKLIB Q: 1 fix, 2 float, 3 SBAS, 4 DGPS, 5 single, 6 PPP.
    num_sats : ndarray of int, shape (n,)
        Satellites used (``ns``).
    cov_ned : ndarray, shape (n, 3, 3)
        Position covariance in NED, m^2.
    age : ndarray, shape (n,)
        Age of differential corrections, s (zeros when the file has none).
    ratio : ndarray, shape (n,)
        Ambiguity ratio test value (zeros when the file has none).
    vel_ned : ndarray, shape (n, 3), or None
        NED velocity, m/s, when the file has velocities.
    vel_cov_ned : ndarray, shape (n, 3, 3), or None
        Velocity covariance in NED, (m/s)^2, when the file has its sigmas.
    time_system : str
        The header's time system (``GPST``, ``UTC``, ...).
    """

    t: np.ndarray
    llh: np.ndarray
    quality: np.ndarray
    num_sats: np.ndarray
    cov_ned: np.ndarray
    age: np.ndarray
    ratio: np.ndarray
    vel_ned: Optional[np.ndarray]
    vel_cov_ned: Optional[np.ndarray]
    time_system: str

    def __len__(self):
        return self.t.size


def cov_from_signed_sqrt(sd, cross, pairs):
    """Covariances from RTKLIB's standard deviations and signed-sqrt cross terms.

    Parameters
    ----------
    sd : ndarray, shape (n, 3)
        Standard deviations of the three axes.
    cross : ndarray, shape (n, 3)
        Cross terms as written, ``sign(c) * sqrt(|c|)``.
    pairs : sequence of 3 (i, j)
        The matrix element each cross column belongs to.

    Returns
    -------
    ndarray, shape (n, 3, 3)
        Symmetric covariance, the square of the unit of ``sd``.
    """
    sd = np.asarray(sd, dtype=float)
    cross = np.asarray(cross, dtype=float)
    cov = np.zeros(sd.shape[:-1] + (3, 3))
    for k in range(3):
        cov[..., k, k] = sd[..., k] ** 2
    for k, (i, j) in enumerate(pairs):
        c = np.sign(cross[..., k]) * cross[..., k] ** 2
        cov[..., i, j] = c
        cov[..., j, i] = c
    return cov


def read_pos(path):
    """Read an RTKLIB ``.pos`` file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    PosSolution

    Raises
    ------
    ValueError
        Malformed input, naming the file, line and column (fields counted from 1, the time
        being columns 1-2).
    """
    path = Path(path)
    with path.open("r", encoding="utf-8", errors="replace") as f:
        return parse_pos(f.read().splitlines(), source=str(path))


def parse_pos(lines, source="<pos>"):
    """Parse the lines of a ``.pos`` file (see :func:`read_pos`).

    Parameters
    ----------
    lines : iterable of str
    source : str
        Name used in error messages.
    """
    header, rows = None, []
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        if text.startswith("%"):
            words = text.lstrip("%").split()
            if words and words[0].upper() in _TIME_SYSTEMS and len(words) > 1:
                header = (lineno, _expand_header(words, source, lineno))
            continue
        if header is None:
            raise ValueError(f"{source}:{lineno}: data before the column header line "
                             "('%  GPST  latitude(deg) ...')")
        rows.append((lineno, text.split()))
    if header is None:
        raise ValueError(f"{source}: no column header line ('%  GPST  latitude(deg) ...')")
    if not rows:
        raise ValueError(f"{source}: no solution epochs")
    table = _parse_rows(rows, header[1], source)
    return _solution_from_table(table, header[1][0], f"{source}:{header[0]}")


def _expand_header(words, source, lineno):
    """Header words to ``[time_system, 'time_a', 'time_b', col, ...]``.

    One name a field.
    """
    names = [words[0].upper(), "time_a", "time_b"]
    for w in words[1:]:
        key = w.split("(")[0].lower()
        if "baseline" in key:
            raise ValueError(f"{source}:{lineno}: baseline solutions ({w}) need the base "
                             "position; write llh or xyz output instead")
        if "(d'" in w:
            names += [key + "_d", key + "_m", key + "_s"]
        else:
            names.append(_ALIASES.get(key, key))
    if "latitude" not in names and "latitude_d" not in names and "x-ecef" not in names:
        raise ValueError(f"{source}:{lineno}: header names no position columns "
                         "(latitude/longitude/height or x-ecef/y-ecef/z-ecef)")
    return names


def _parse_rows(rows, names, source):
    """Each data row to floats by column name; the time fields to the Unix-style count."""
    ncol = len(names) - 1
    values = np.empty((len(rows), ncol))
    for r, (lineno, fields) in enumerate(rows):
        if len(fields) != ncol:
            raise ValueError(f"{source}:{lineno}: {len(fields)} fields, the header names "
                             f"{ncol} (time as 2 fields)")
        values[r, 0] = _parse_time(fields[0], fields[1], source, lineno)
        for c in range(2, ncol):
            values[r, c] = _parse_float(fields[c], source, lineno, c + 1, names[c + 1])
        if names[3].endswith("_d"):
            _dms_to_deg(values[r], fields, names)
    table = {name: values[:, k - 1] for k, name in enumerate(names) if k >= 3}
    table["t"] = values[:, 0]
    return table


def _parse_float(text, source, lineno, column, name):
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{source}:{lineno}: column {column} ({name}): cannot read "
                         f"{text!r} as a number") from None


def _parse_time(first, second, source, lineno):
    """Calendar ``yyyy/mm/dd hh:mm:ss.sss`` or ``week tow`` to the Unix-style count, s."""
    try:
        if "/" in first:
            year, month, day = (int(x) for x in first.split("/"))
            hms = second.split(":")
            hour, minute, sec = int(hms[0]), int(hms[1]), float(hms[2])
            whole = calendar.timegm((year, month, day, hour, minute, 0, 0, 0, 0))
            return whole + sec
        week, tow = int(first), float(second)
    except (ValueError, IndexError, OverflowError):
        raise ValueError(f"{source}:{lineno}: columns 1-2 (time): cannot read "
                         f"{first!r} {second!r} as 'yyyy/mm/dd hh:mm:ss.sss' or "
                         "'week tow'") from None
    if week < 0 or not 0.0 <= tow < _WEEK + 1.0:
        raise ValueError(f"{source}:{lineno}: columns 1-2 (time): week {week}, time of "
                         f"week {tow} out of range")
    return GPS_EPOCH_UNIX + week * _WEEK + tow


def _dms_to_deg(row, fields, names):
    """Replace the d, m, s fields of latitude and longitude by degrees in ``_d``.

    The table is changed in place.
    """
    for key in ("latitude", "longitude"):
        k = names.index(key + "_d") - 1
        sign = -1.0 if fields[k].startswith("-") else 1.0
        row[k] = sign * (abs(row[k]) + row[k + 1] / 60.0 + row[k + 2] / 3600.0)


def _solution_from_table(table, time_system, where):
    """The parsed columns to a :class:`PosSolution` (llh or xyz).

    ``where``: the header.
    """
    zeros = np.zeros(table["t"].size)
    xyz = "x-ecef" in table
    need = ["q", "ns"] + (["sdx", "sdy", "sdz"] if xyz else ["sdn", "sde", "sdu"])
    missing = [name for name in need if name not in table]
    if missing:
        raise ValueError(f"{where}: the header names no column {', '.join(missing)}")
    if xyz:
        llh, cov_ned, vel, vel_cov = _from_ecef(table)
    else:
        llh, cov_ned, vel, vel_cov = _from_llh(table)
    return PosSolution(
        t=table["t"], llh=llh, quality=table["q"].astype(int),
        num_sats=table["ns"].astype(int), cov_ned=cov_ned,
        age=table.get("age", zeros), ratio=table.get("ratio", zeros),
        vel_ned=vel, vel_cov_ned=vel_cov, time_system=time_system)


def _columns(table, names):
    """Stack the named columns, shape (n, len(names)); None when any is missing."""
    if not all(name in table for name in names):
        return None
    return np.stack([table[name] for name in names], axis=-1)


def _from_llh(table):
    """llh output: ENU covariances (signed-sqrt cross terms) to NED."""
    lat_key = "latitude" if "latitude" in table else "latitude_d"
    lon_key = "longitude" if "longitude" in table else "longitude_d"
    llh = np.stack([np.radians(table[lat_key]), np.radians(table[lon_key]),
                    table["height"]], axis=-1)
    cov_ned = _enu_cov_to_ned(_columns(table, ["sde", "sdn", "sdu"]),
                              _columns(table, ["sdne", "sdeu", "sdun"]))
    vel_enu = _columns(table, ["ve", "vn", "vu"])
    vel = None if vel_enu is None else vel_enu @ _ENU_TO_NED.T
    vel_cov = None
    if vel is not None:
        vel_cov = _enu_cov_to_ned(_columns(table, ["sdve", "sdvn", "sdvu"]),
                                  _columns(table, ["sdvne", "sdveu", "sdvun"]))
    return llh, cov_ned, vel, vel_cov


def _enu_cov_to_ned(sd_enu, cross):
    """ENU sigmas (e, n, u) and RTKLIB's cross terms (ne, eu, un) to NED covariances."""
    if sd_enu is None:
        return None
    if cross is None:
        cross = np.zeros_like(sd_enu)
    cov_enu = cov_from_signed_sqrt(sd_enu, cross, _ENU_CROSS)
    return _ENU_TO_NED @ cov_enu @ _ENU_TO_NED.T


def _from_ecef(table):
    """xyz output: ECEF position, covariance and velocity rotated to NED at each epoch."""
    r_e = _columns(table, ["x-ecef", "y-ecef", "z-ecef"])
    llh = ecef_to_llh(r_e)
    mat = mat_ne(llh[:, 0], llh[:, 1])
    mat_t = np.swapaxes(mat, -1, -2)
    sd = _columns(table, ["sdx", "sdy", "sdz"])
    cov_ned = None
    if sd is not None:
        cross = _columns(table, ["sdxy", "sdyz", "sdzx"])
        cov_e = cov_from_signed_sqrt(sd, np.zeros_like(sd) if cross is None else cross,
                                     _XYZ_CROSS)
        cov_ned = mat @ cov_e @ mat_t
    vel_e = _columns(table, ["vx-ecef", "vy-ecef", "vz-ecef"])
    vel = vel_cov = None
    if vel_e is not None:
        vel = np.einsum("nij,nj->ni", mat, vel_e)
        sdv = _columns(table, ["sdvx", "sdvy", "sdvz"])
        if sdv is not None:
            crossv = _columns(table, ["sdvxy", "sdvyz", "sdvzx"])
            cov_v = cov_from_signed_sqrt(
                sdv, np.zeros_like(sdv) if crossv is None else crossv, _XYZ_CROSS)
            vel_cov = mat @ cov_v @ mat_t
    return llh, cov_ned, vel, vel_cov
