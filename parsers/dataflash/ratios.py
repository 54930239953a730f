"""ArduPilot logs with XKF4/NKF4 but no XKF3 (``EK3_LOG_LEVEL`` = 1 logs XKF4 only): ratio streams.

XKF4 holds ``100 * sqrt(test ratio)`` per core for velocity (pooled over the velocity axes),
horizontal position (pooled over N, E), height, compass (max over the axes and yaw) and airspeed;
without XKF3 there is no innovation, so each ratio is a ratios-only stream (innovation NaN): the
NIS verdict and the rejections come from the ratio alone (``pooled`` / ``exact`` / ``worst_axis``
as in :mod:`.ekf`), and whiteness, bias and delay cannot be evaluated.  A row is a new
fusion when its ratio changed (XKF4 is a 10-25 Hz snapshot); a GNSS fix whose fusion left the
quantised ratio unchanged is credited back from the GPS fix times (``credit_fixes``), and a ratio
of 0.00 (below the 0.01 quantum) counts while the filter says it is using GPS.  Ratios truncated
to 0.00-0.02 carry little information: a quiet SITL flight may leave too few changed rows.
"""

from __future__ import annotations

import numpy as np

from .ekf import SS_CONST_POS_MODE, SS_USING_GPS, TIMEOUT_BIT, EkfParams, _stream, changed_rows, credit_fixes
from .records import Table
from ..model import InnovationStream

NOTE = "XKF4 only (no XKF3 logged, EK3_LOG_LEVEL=1?): test ratio without innovation"


def xkf4_only_streams(core: int, x4: Table, xs: Table | None, name4: str, params: EkfParams,
                      hgt_sensor: str | None, hgt_note: str, vel_axes: int, vel_note: str,
                      rate_note: str, gps_fix_us: np.ndarray | None = None) -> list[InnovationStream]:
    t = x4["TimeUS"].astype(np.int64)
    n = len(t)
    ts = x4["TS"].astype(np.int64) if "TS" in x4 else np.zeros(n, np.int64)
    ss = x4["SS"].astype(np.int64) if "SS" in x4 else np.zeros(n, np.int64)
    mag_3d = None
    if xs is not None and "MAG_FUSION" in xs and len(xs) == n:
        mag_3d = xs["MAG_FUSION"].astype(int) >= 2
    specs = [("gnss_vel", "SV", "pooled", "pooled", "NED"[:vel_axes], "m/s", [vel_note]),
             ("gnss_pos", "SP", "pooled", "pooled", ("N", "E"), "m", [])]
    if hgt_sensor is not None:
        specs.append((hgt_sensor, "SH", "exact", "per_axis", ("D",), "m", [hgt_note]))
    if mag_3d is None or mag_3d.any():
        specs.append(("mag", "SM", "worst_axis", "max_over_axes", ("X", "Y", "Z"), "Gauss",
                      ["SM = sqrt(max over the axes)" + ("" if mag_3d is not None else
                                                         "; yaw-only or 3-axis fusion unknown (no XKFS)")]))
    if mag_3d is not None and (~mag_3d).any():
        specs.append(("heading", "SM", "exact", "per_axis", ("yaw",), "rad", ["yaw fusion rows (XKFS.MAG_FUSION 1)"]))
    if "SVT" in x4:
        specs.append(("airspeed", "SVT", "exact", "per_axis", ("tas",), "m/s", []))
    out = []
    for sensor, col, kind, trk, axes, units, notes in specs:
        v = x4[col].astype(np.float64)
        v = np.where(v < 0, v + 655.36, v)          # old int16 logs wrap above 327.67
        r = v * v
        g, gname, gnotes = params.gate(sensor)
        nu = np.full((n, len(axes)), np.nan)
        invalid = r == 0
        new = changed_rows(v)
        if sensor in ("gnss_vel", "gnss_pos", "gnss_hgt"):
            invalid = invalid & ((ss & SS_USING_GPS) == 0)
            new = credit_fixes(t, new, gps_fix_us)
        if sensor == "mag" and mag_3d is not None:
            invalid = invalid | ~mag_3d
        if sensor == "heading":
            invalid = invalid | mag_3d
        resets = (ts >> TIMEOUT_BIT.get(sensor, 31)) & 1 == 1
        limit = np.where(ss & SS_CONST_POS_MODE, 3.0, 1.0) if kind == "exact" and units == "m" else 1.0
        s = _stream(sensor, core, t, nu, r, g, gname, gnotes, kind, trk, axes, units, name4,
                    [f"{name4}.{col}"], new, invalid, resets, r > limit, params,
                    [NOTE] + notes, rate_note=rate_note)
        if s is not None:
            out.append(s)
    return out
