"""ArduPilot EKF3/EKF2 innovation streams rebuilt from XKF3/XKF4/XKF5 (NKF* for EKF2).

What ArduPilot logs per core and per sensor is the innovation ``nu`` (XKF3) and the square root
of the test ratio (XKF4), ``sqrt(r)`` with ``r = nu^2 / (g^2 S)``.  The innovation variance ``S``
is not logged; it is rebuilt from ``nu``, ``r`` and the gate ``g`` (param/100 sigma, at least 1):

* ``exact`` (one axis: height, airspeed, yaw):  ``S = nu^2 / (g^2 r)``; NIS ``= g^2 r`` exactly.
* ``pooled`` (GNSS NE position, k=2; GNSS velocity, k=2 or 3): ArduPilot's ratio is
  ``r = sum(nu_i^2) / (g^2 sum(S_i))``.  Assuming one variance shared by the axes (R is equal on
  the axes and P_NN ~ P_EE), ``S = sum(nu_i^2) / (g^2 r k)`` in every column, so the pooled NIS
  ``sum(nu_i^2)/S = k g^2 r``.  For 3-D velocity the vertical S really differs (noted).
* ``worst_axis`` (3-axis magnetometer): only ``r = max_i nu_i^2/(g^2 S_i)`` is logged and the
  axis is unknown.  Under the same shared-variance assumption ``S = max_i(nu_i^2) / (g^2 r)``,
  which is exact on the worst axis and a lower bound elsewhere; NIS_3 lies in ``[g^2 r, 3 g^2 r]``.

``S`` is NaN where it is undefined: the logged sqrt ratio is 0 (below its 0.01 quantum, so
``r < 1e-4`` and ``S`` would be infinite) or ``sum(nu^2)`` is 0 (S would be 0).  Both ``nu``
(0.01 m, 1 mGauss) and ``sqrt(r)`` (0.01) are quantised, so S carries a relative error of about
``0.01/nu + 0.01/sqrt(r)``; it is meaningful only for the larger innovations.

Quantisation of the ratio: the firmware writes ``(int16_t)(100 * sqrt(r))`` (EKF2 and EKF3,
``AP_NavEKF*_Logging.cpp``), a truncation, so a logged value ``k/100`` means
``sqrt(r)`` in ``[k/100, (k+1)/100)``.  ``test_ratio`` is the logged value squared, exactly as
logged (the NIS ``g^2 (sqrt r)^2`` reproduces the log); it is biased low by up to
``(2k+1)/10^4`` - a large relative error below a logged 0.1, negligible near the gate.

Rejection (``rejected``): the logged ratio > 1 (the firmware's own test), except: height is
accepted up to 3 in constant-position mode (XKF4.SS bit 7, AID_NONE on the ground); EKF3
airspeed is also rejected while XKF4.SS bit 17 (rejecting_airspeed) is set; with
``EK*_GLITCH_RAD <= 0`` GNSS failing the gate is clipped and fused, never rejected; a failed yaw
test blocks fusion only in flight (applied by the caller once in-air intervals are known).
Rows with the sensor's XKF4.TS timeout bit set are dropped as resets (the firmware resets the
state to the measurement and zeroes the ratio); XKF4.FS faults are filter-wide, not per sensor,
and are not used.  ``fused`` is ``not rejected``.

De-duplication: XKF* are snapshots at the logging rate (10-25 Hz) while GNSS fuses at ~5 Hz, so
values repeat.  A row enters a stream only if its (innovation, ratio) tuple differs from the
previous row of the same core; the rest are counted as ``dropped_duplicates``.  For GNSS
streams a GPS fix whose fusion left the quantised values unchanged (common in SITL, where
innovations are 0.00-0.02) is credited back to the first row after its arrival
(:func:`credit_fixes`), at most one row per fix.  EKF3/EKF2 write
the GNSS *velocity* innovations only when velocity is fused, so while velocity is rejected SV
changes and IVN..IVD stay frozen: such rows are kept (the ratio is a new test) but their
innovation and variance are set to NaN (stale), counted in the provenance notes.

GNSS velocity is gated against another variance than it is fused with (EKF2/EKF3
``FuseVelPosNED``; :func:`velocity_fusion_scale`).  The test uses, on every axis,
``R_chk = VELNE_M_NSE^2 + (0.05 accNavMag)^2`` ("we don't want the acceptance radius to increase
with reported GPS accuracy"); the fusion uses ``max(sAcc_env, VELNE_M_NSE)^2`` on N and E and
``max(sAcc_env, VELD_M_NSE)^2`` on D when the receiver reports a speed accuracy (``sAcc_env``:
:func:`speed_accuracy_envelope`), else ``VELNE^2 + (0.05 a)^2`` and ``VELD^2 + (0.07 a)^2``, times
the satellite-count scaler squared.  So ``sum S`` from SV is rebuilt as ``sum P + k R_chk`` and
moved to ``sum P + sum R_fuse`` (:func:`apply_velocity_fusion_noise`, once the log's IMU
acceleration is known); the stream's variance is the fused one and its
``ratio_variance_scale`` carries ``sum S_chk / sum S_fuse`` into the ratio-based NIS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .records import Table
from ..model import InnovationStream, Provenance, hold_onto

# (sensor) -> (gate param suffix, default gate in hundredths of sigma, noise suffix, delay param)
# EKF3 and EKF2 share suffixes; the prefix is EK3_ or EK2_.
GATES = {
    "gnss_vel": ("VEL_I_GATE", 500, "VELNE_M_NSE"),
    "gnss_pos": ("POS_I_GATE", 500, "POSNE_M_NSE"),
    "baro_hgt": ("HGT_I_GATE", 500, "ALT_M_NSE"),
    "gnss_hgt": ("HGT_I_GATE", 500, "POSNE_M_NSE"),
    "rng_hgt": ("HGT_I_GATE", 500, "RNG_M_NSE"),
    "ev_hgt": ("HGT_I_GATE", 500, "ALT_M_NSE"),
    "mag": ("MAG_I_GATE", 300, "MAG_M_NSE"),
    "heading": ("YAW_I_GATE", 300, "YAW_M_NSE"),
    "airspeed": ("EAS_I_GATE", 400, "EAS_M_NSE"),
    "optical_flow": ("FLOW_I_GATE", 300, "FLOW_M_NSE"),
    "hagl": ("RNG_I_GATE", 500, "RNG_M_NSE"),
}

#: XKF4.TS timeout bit per sensor (AP_Nav_Common.h nav_timeouts).
TIMEOUT_BIT = {"gnss_pos": 0, "gnss_vel": 1, "baro_hgt": 2, "gnss_hgt": 2, "rng_hgt": 2,
               "ev_hgt": 2, "mag": 3, "heading": 3, "airspeed": 4}

SS_CONST_POS_MODE = 1 << 7       # nav_filter_status.const_pos_mode (AID_NONE)
SS_USING_GPS = 1 << 13           # position fused from GPS within the last 4 s
SS_REJECTING_AIRSPEED = 1 << 17  # EKF3 only


#: the manoeuvre terms of the GNSS velocity noise (EKF2/EKF3 gpsNEVelVarAccScale, gpsDVelVarAccScale)
VEL_ACC_SCALE_NE, VEL_ACC_SCALE_D = 0.05, 0.07
#: firmware defaults of (VELNE_M_NSE, VELD_M_NSE), used where the log lacks them
VEL_NOISE_DEFAULT = {"EK3_": (0.3, 0.5), "EK2_": (0.5, 0.7)}
#: above this share of the check variance the manoeuvre term makes the fused variance unrecoverable
MANOEUVRE_SHARE_MAX = 0.5
#: a receiver accuracy this old at a fusion is not used (the firmware times GPS out after 1 s)
RECEIVER_MAX_AGE_US = 1_000_000


class EkfParams:
    """Gate/noise/delay parameters of one EKF (``EK3_`` or ``EK2_``) with defaults noted."""

    def __init__(self, params: dict[str, float], prefix: str, vehicle: str):
        self.p = params
        self.prefix = prefix
        self.vehicle = vehicle

    def gate(self, sensor: str) -> tuple[float, str, list[str]]:
        """Gate in sigma = max(param/100, 1), the parameter name, notes (default used...)."""
        suffix, default, _ = GATES[sensor]
        name = self.prefix + suffix
        notes = []
        if sensor == "optical_flow" and self.vehicle == "plane":
            default = 500
        if name in self.p:
            raw = float(self.p[name])
        else:
            raw = float(default)
            notes.append(f"{name} not in the log; firmware default {default} used")
        g = max(raw / 100.0, 1.0)
        if raw / 100.0 < 1.0:
            notes.append(f"{name}={raw:g} is below 100; the firmware clamps the gate to 1 sigma")
        return g, name, notes

    def noise(self, sensor: str, axis_d: bool = False) -> str:
        suffix = GATES[sensor][2]
        if sensor == "gnss_vel" and axis_d:
            suffix = "VELD_M_NSE"
        return self.prefix + suffix

    def delay(self, sensor: str) -> tuple[str | None, str | None]:
        """(delay parameter, note) - GNSS lag comes from the GPS driver unless overridden."""
        if sensor in ("gnss_vel", "gnss_pos", "gnss_hgt"):
            for name in (self.prefix + "GPS_DELAY", "GPS1_DELAY_MS", "GPS_DELAY_MS"):
                if name in self.p:
                    note = None
                    if name != self.prefix + "GPS_DELAY" and float(self.p[name]) == 0:
                        note = f"{name}=0: the GPS driver's own lag is used (u-blox: 120-220 ms)"
                    return name, note
            return "GPS1_DELAY_MS", "no GPS delay parameter in the log"
        if sensor in ("baro_hgt", "rng_hgt", "ev_hgt", "hagl"):
            return self.prefix + "HGT_DELAY", None
        if sensor == "optical_flow":
            return self.prefix + "FLOW_DELAY", None
        if sensor == "mag":
            return None, "magnetometer delay is fixed in the firmware (magDelay_ms = 60 ms)"
        if sensor == "airspeed":
            return None, "airspeed delay is fixed in the firmware (tasDelay_ms = 100 ms)"
        return None, None


def height_sensor(params: dict[str, float], prefix: str) -> tuple[str | None, str]:
    """Height source of XKF3.IPD from EK3_SRC1_POSZ / EK2_ALT_SOURCE (None: no height fusion)."""
    if prefix == "EK3_":
        name = "EK3_SRC1_POSZ"
        src = int(params.get(name, 1))
        mapping = {0: None, 1: "baro_hgt", 2: "rng_hgt", 3: "gnss_hgt", 4: None, 6: "ev_hgt"}
    else:
        name = "EK2_ALT_SOURCE"
        src = int(params.get(name, 0))
        mapping = {0: "baro_hgt", 1: "rng_hgt", 2: "gnss_hgt", 3: None}
    sensor = mapping.get(src, "baro_hgt")
    note = f"height source {name}={src} -> {sensor or 'not mapped (beacon/none)'}"
    return sensor, note


def changed_rows(*cols: np.ndarray) -> np.ndarray:
    """True where any column differs from the previous row (the first row is always new)."""
    n = len(cols[0])
    new = np.zeros(n, dtype=bool)
    if n == 0:
        return new
    new[0] = True
    for c in cols:
        c = c.reshape(n, -1)
        new[1:] |= np.any(c[1:] != c[:-1], axis=1)
    return new


def credit_fixes(t: np.ndarray, new: np.ndarray, fix_us: np.ndarray | None) -> np.ndarray:
    """Add the GNSS fusions that the value-change rule merged (identical quantised values).

    For each GPS fix j (arrival time a_j), look at the log rows in [a_j, a_{j+1}): if none of
    them changed, the fix was fused with the same quantised innovation and ratio as before, and
    the first of those rows is counted as a new fusion.  Each fix adds at most one row and a
    fix already visible as a changed row adds nothing, so fusions are never counted twice.
    """
    if fix_us is None or len(fix_us) == 0 or len(t) == 0:
        return new
    lo = np.searchsorted(t, fix_us, side="left")
    hi = np.append(lo[1:], np.searchsorted(t, fix_us[-1] + 1_000_000, side="left"))
    cs = np.concatenate([[0], np.cumsum(new)])
    silent = (hi > lo) & (cs[hi] - cs[lo] == 0)
    out = new.copy()
    out[lo[silent]] = True
    return out


def implied_variance(nu: np.ndarray, ratio: np.ndarray, gate: float, kind: str) -> np.ndarray:
    """Innovation variance implied by the logged squared ratio (see the module docstring).

    ``nu`` (n, k), ``ratio`` (n,) squared gate-normalised ratio.  Returns (n, k); NaN where
    the ratio is 0 or the innovations are all 0.
    """
    nu2 = nu.astype(np.float64) ** 2
    k = nu.shape[1]
    if kind == "pooled":
        num = nu2.sum(axis=1) / k
    elif kind == "worst_axis":
        num = nu2.max(axis=1)
    else:  # exact, one axis
        num = nu2[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = num / (gate * gate * ratio)
    s[~(ratio > 0) | ~(num > 0) | ~np.isfinite(s)] = np.nan
    return np.repeat(s[:, None], k, axis=1)


def speed_accuracy_envelope(t_us: np.ndarray, sacc: np.ndarray, floor: float) -> np.ndarray:
    """The firmware's ``gpsSpdAccuracy`` after each fix: a decaying peak-hold of the receiver's sAcc.

    ``readGpsData``: ``a = clip(0.0002 dt_ms, 0, 1)`` with ``dt_ms`` the time since the previous
    fix (a 5 s time constant), ``e = max(e (1 - a), sAcc)``, capped at 50 m/s and floored at
    ``floor`` (VELNE_M_NSE); 0 while the receiver reports no accuracy (sAcc <= 0).  A recursive
    maximum, so a loop (one step per fix, ~10 k per hour).
    """
    out = np.empty(len(sacc))
    e, prev = 0.0, None
    for i, (t, s) in enumerate(zip(t_us.tolist(), np.asarray(sacc, float).tolist())):
        if prev is not None:
            e *= 1.0 - min(max(0.0002 * (t - prev) / 1000.0, 0.0), 1.0)
        prev = t
        e = max(min(max(e, s), 50.0), floor) if s > 0 else 0.0
        out[i] = e
    return out


def gnss_noise_scaler(nsats: np.ndarray) -> np.ndarray:
    """``gpsNoiseScaler``: the fused GNSS R is multiplied by its square; 1 with 6 or more
    satellites, 1.4 with 5, 2 with fewer."""
    return np.where(nsats >= 6, 1.0, np.where(nsats == 5, 1.4, 2.0))


@dataclass
class VelocityFusionInputs:
    """What the fused GNSS velocity R depends on besides the parameters (:func:`velocity_fusion_scale`).

    ``fix_us``/``sacc``/``nsats``: the receiver's fixes (GPA.SAcc, GPS.NSats of instance 0;
    ``nsats`` None where not logged); ``acc_us``/``acc``: the magnitude of the vehicle's kinematic
    NED acceleration (``accNavMag``: the firmware low-passes the IMU's, gravity removed).
    """

    fix_us: np.ndarray
    sacc: np.ndarray
    nsats: np.ndarray | None
    acc_us: np.ndarray
    acc: np.ndarray


def nav_acceleration(t_us: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
    """``|d v_NED / dt|`` between rows: ``accNavMag`` where no IMU acceleration is logged (it carries
    the filter's velocity resets, which the IMU's does not)."""
    if len(t_us) < 2:
        return np.zeros(len(t_us))
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.gradient(np.asarray(vel_ned, float), t_us * 1e-6, axis=0)
    mag = np.sqrt((a * a).sum(axis=1))
    return np.where(np.isfinite(mag), mag, 0.0)


def velocity_fusion_scale(t_us: np.ndarray, nu: np.ndarray, ratio: np.ndarray, gate: float,
                          params: EkfParams, inputs: VelocityFusionInputs,
                          usable: np.ndarray | None = None, sacc_source: str = "GPA.SAcc",
                          acc_source: str = "IMU") -> tuple[np.ndarray, np.ndarray, str]:
    """Per row: (``sum S_chk / sum S_fuse``, ``sum S_fuse / k``, a note) of the pooled velocity test.

    ``sum S_chk = sum nu^2 / (g^2 r)`` (the logged ratio), ``sum P = sum S_chk - k R_chk``, and
    ``sum S_fuse = sum P + sum_i R_fuse_i`` (module docstring).  Rows where ``sum S_chk`` is
    undefined (ratio or innovations 0) take ``sum P`` from the nearest defined row before them
    (the next one at the start), as do rows not ``usable`` (frozen innovations); ``sum P`` is
    floored at 0 against quantisation.  Rows whose manoeuvre term ``k (0.05 a)^2`` is over
    ``MANOEUVRE_SHARE_MAX`` of ``sum S_chk`` keep ``sum S_chk`` (scale 1).
    """
    k = nu.shape[1]
    pre = params.prefix
    ne_default, d_default = VEL_NOISE_DEFAULT.get(pre, VEL_NOISE_DEFAULT["EK3_"])
    vne = float(params.p.get(pre + "VELNE_M_NSE", ne_default))
    vd = float(params.p.get(pre + "VELD_M_NSE", d_default))
    vne_c, vd_c = min(max(vne, 0.05), 5.0), min(max(vd, 0.05), 5.0)
    acc = np.interp(t_us, inputs.acc_us, inputs.acc) if len(inputs.acc_us) else np.zeros(len(t_us))
    r_chk = vne_c ** 2 + (VEL_ACC_SCALE_NE * acc) ** 2
    env = speed_accuracy_envelope(inputs.fix_us, inputs.sacc, vne)
    held = np.nan_to_num(hold_onto(inputs.fix_us, env, t_us, RECEIVER_MAX_AGE_US))
    reported = held > 0
    r_ne = np.where(reported, np.clip(held, vne, 50.0) ** 2, r_chk)
    r_d = np.where(reported, np.clip(held, vd, 50.0) ** 2, vd_c ** 2 + (VEL_ACC_SCALE_D * acc) ** 2)
    scaler = np.ones(len(t_us))
    if inputs.nsats is not None and len(inputs.nsats):
        ns = hold_onto(inputs.fix_us, inputs.nsats, t_us, RECEIVER_MAX_AGE_US)
        scaler = np.where(np.isfinite(ns), gnss_noise_scaler(ns), 1.0)
    r_fuse_sum = (2 * r_ne + (r_d if k == 3 else 0.0)) * scaler ** 2
    nu2 = (nu.astype(np.float64) ** 2).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        p_sum = nu2 / (gate * gate * ratio) - k * r_chk
    ok = np.isfinite(p_sum) & (ratio > 0) & (nu2 > 0)
    if usable is not None:
        ok &= usable
    if ok.any():
        idx = np.flatnonzero(ok)
        j = np.clip(np.searchsorted(idx, np.arange(len(t_us)), side="right") - 1, 0, None)
        p_sum = np.where(ok, p_sum, p_sum[idx[j]])
    else:
        p_sum = np.zeros(len(t_us))
    p_sum = np.maximum(p_sum, 0.0)
    s_chk_sum = p_sum + k * r_chk
    s_fuse_sum = p_sum + r_fuse_sum
    # where the manoeuvre term dominates the check variance, sum P is the difference of two large,
    # uncertain numbers (accNavMag is the firmware's low-passed IMU acceleration, not ours): the
    # row keeps the test's own variance instead of a move the log cannot support
    shaky = k * (VEL_ACC_SCALE_NE * acc) ** 2 > MANOEUVRE_SHARE_MAX * s_chk_sum
    s_fuse_sum = np.where(shaky, s_chk_sum, s_fuse_sum)
    scale = s_chk_sum / s_fuse_sum
    src = (f"receiver sAcc ({sacc_source}, envelope) floored at {pre}VELNE_M_NSE={vne:g}/"
           f"{pre}VELD_M_NSE={vd:g}" if reported.any() else
           f"no receiver sAcc: {pre}VELNE_M_NSE={vne:g}/{pre}VELD_M_NSE={vd:g} plus the manoeuvre terms")
    note = (f"SV is gated against R_chk = {pre}VELNE_M_NSE^2 + (0.05 accNavMag)^2 on every axis, "
            f"the fusion uses {src}; S and the NIS are moved to the fused variance "
            f"(median sum S_chk / sum S_fuse {float(np.median(scale)):.2f}; accNavMag from {acc_source})")
    if shaky.any():
        note += (f"; {int(shaky.sum())} rows where the manoeuvre term is over {MANOEUVRE_SHARE_MAX:g} of the "
                 "check variance keep the test's variance (the move is not recoverable there)")
    return scale, s_fuse_sum / k, note


def apply_velocity_fusion_noise(s: InnovationStream, params: EkfParams, inputs: VelocityFusionInputs | None,
                                sacc_source: str = "GPA.SAcc", acc_source: str = "IMU",
                                missing: str = "no receiver accuracy (GPA.SAcc) logged") -> None:
    """Move a pooled GNSS velocity stream from its test variance to its fused one, in place
    (:func:`velocity_fusion_scale` on its rows; frozen innovations are not used).  Without
    innovations (ratios-only streams) the covariance share is taken as 0, the largest move;
    without ``inputs`` a note (``missing``: why) says the NIS is the gate test's."""
    if inputs is None:
        s.provenance.notes.append(f"{missing}: S and the NIS are those of the gate test (R_chk = "
                                  "VELNE_M_NSE^2 + manoeuvre term), not of the fusion")
        return
    nu = s.innovation
    usable = np.isfinite(nu).all(axis=1)
    scale, fused, note = velocity_fusion_scale(s.time_us, np.where(usable[:, None], nu, 0.0),
                                               s.test_ratio[:, 0], s.gate, params, inputs, usable,
                                               sacc_source, acc_source)
    if not usable.any():
        note += "; without innovations sum P is taken as 0 (the largest move)"
    s.innovation_variance = np.where(np.isfinite(s.innovation_variance), fused[:, None], np.nan)
    s.ratio_variance_scale = scale
    s.provenance.notes.append(note)


def _stream(sensor, core, t, nu, ratio, gate, gate_name, gate_notes, kind, trk, axes, units,
            topic, fields, new, invalid, resets, rejected, params: EkfParams, extra_notes=(),
            noise=None, stale=None, ratio_is_sqrt=True, rate_note=None) -> InnovationStream | None:
    """Assemble one stream from per-log-row arrays and row masks (new/invalid/resets)."""
    keep = new & ~invalid & ~resets
    if not keep.any():
        return None
    n_dup = int((~new & ~invalid & ~resets).sum())
    nu = nu[keep].astype(np.float64)
    r = ratio[keep].astype(np.float64)
    var = implied_variance(nu, r, gate, kind)
    k = nu.shape[1]
    tr = np.full((len(r), k), np.nan)
    tr[:, 0] = r
    notes = list(gate_notes) + list(extra_notes)
    undefined = int((~np.isfinite(var[:, 0])).sum())
    if undefined:
        notes.append(f"{undefined} of {len(r)} rows have an undefined implied variance (NaN): "
                     "logged sqrt ratio 0 (truncated below 0.01) or zero innovation; their NIS "
                     "is known (< gate^2 x 1e-4, or gate^2 x ratio) but not through S, so "
                     "statistics over the finite-S rows alone are biased high; "
                     "gate^2 x test_ratio (x dim for pooled) is the NIS on every row")
    if stale is not None:
        st = stale[keep]
        if st.any():
            nu[st] = np.nan
            var[st] = np.nan
            notes.append(f"{int(st.sum())} rejected rows carry frozen (stale) velocity "
                         "innovations: innovation and variance set to NaN, ratio kept")
    delay_param, delay_note = params.delay(sensor)
    if delay_note:
        notes.append(delay_note)
    rej = rejected[keep]
    return InnovationStream(
        sensor=sensor, instance=int(core), time_us=t[keep].astype(np.int64), innovation=nu,
        innovation_variance=var, test_ratio=tr, gate=float(gate), fused=~rej, rejected=rej,
        axes=tuple(axes), units=units,
        provenance=Provenance(topic=topic, fields=list(fields), notes=notes,
                              dropped_duplicates=n_dup,
                              dropped_resets=int((resets & ~invalid).sum()),
                              dropped_invalid=int(invalid.sum())),
        nis_kind=kind, test_ratio_kind=trk, gate_param=gate_name,
        noise_param=noise or params.noise(sensor), delay_param=delay_param,
        rate_note=rate_note,
        # firmware logs (int)(100 * sqrt(ratio)): truncated to 0.01
        ratio_quantum=0.01 if ratio_is_sqrt else None,
    )


def core_streams(core: int, x3: Table, x4: Table, x5: Table | None, xs: Table | None,
                 names: dict[str, str], params: EkfParams, hgt_sensor: str | None,
                 hgt_note: str, clip_mode: bool, vel_axes: int, vel_note: str,
                 mag_units_scaled: bool, rate_note: str,
                 gps_fix_us: np.ndarray | None = None) -> list[InnovationStream]:
    """All innovation streams of one core from its (time-aligned) XKF3/XKF4 rows.

    ``gps_fix_us``: arrival times of the GPS fixes, to recover GNSS fusions whose quantised
    values repeat (:func:`credit_fixes`); None keeps the plain value-change rule.
    """
    out: list[InnovationStream] = []
    t = x3["TimeUS"].astype(np.int64)
    zero = np.zeros(len(t), dtype=np.int64)
    ts = x4["TS"].astype(np.int64) if "TS" in x4 else zero   # absent in exotic formats
    ss = x4["SS"].astype(np.int64) if "SS" in x4 else zero
    n3, n4 = names["3"], names["4"]

    def ratio(col):
        v = x4[col].astype(np.float64)
        # old 'c' (int16*100) logs wrap negative above 327.67: a negative value is a huge ratio
        v = np.where(v < 0, v + 655.36, v)
        return v * v

    def timeout(sensor):
        return (ts >> TIMEOUT_BIT[sensor]) & 1 == 1

    def add(s):
        if s is not None:
            out.append(s)

    # -- GNSS velocity (pooled over 2 or 3 axes) ---------------------------------------------
    sensor = "gnss_vel"
    cols = ["IVN", "IVE", "IVD"][:vel_axes]
    nu = np.column_stack([x3[c] for c in cols])
    r = ratio("SV")
    g, gname, gnotes = params.gate(sensor)
    new = credit_fixes(t, changed_rows(nu, x4["SV"]), gps_fix_us)
    # all-zero rows are "not fusing GPS" unless the filter says it is using GPS (perfect SITL)
    using_gps = (ss & SS_USING_GPS) != 0
    invalid = (r == 0) & np.all(nu == 0, axis=1) & ~using_gps
    stale = np.zeros(len(t), bool)
    stale[1:] = (r[1:] > 1) & np.all(nu[1:] == nu[:-1], axis=1)
    rej = (r > 1) & (not clip_mode)
    add(_stream(sensor, core, t, nu, r, g, gname, gnotes, "pooled", "pooled", "NED"[:vel_axes],
                "m/s", n3 + "/" + n4, [f"{n3}.{c}" for c in cols] + [f"{n4}.SV"], new, invalid,
                timeout(sensor), rej, params, [vel_note] + (["EK*_GLITCH_RAD<=0: clip mode, "
                "failing samples are fused with inflated variance"] if clip_mode else []),
                stale=stale, rate_note=rate_note))

    # -- GNSS NE position (pooled, k=2) ---------------------------------------------------------
    sensor = "gnss_pos"
    nu = np.column_stack([x3["IPN"], x3["IPE"]])
    r = ratio("SP")
    g, gname, gnotes = params.gate(sensor)
    new = credit_fixes(t, changed_rows(nu, x4["SP"]), gps_fix_us)
    invalid = (r == 0) & np.all(nu == 0, axis=1) & ~using_gps
    resets = timeout(sensor)
    # a NE position reset (OFN/OFE change) makes that row's innovation a reset artefact
    if "OFN" in x4:
        ofs = np.column_stack([x4["OFN"], x4["OFE"]])
        jump = np.zeros(len(t), bool)
        jump[1:] = np.any(ofs[1:] != ofs[:-1], axis=1)
        resets = resets | jump
    add(_stream(sensor, core, t, nu, r, g, gname, gnotes, "pooled", "pooled", ("N", "E"), "m",
                n3 + "/" + n4, [f"{n3}.IPN", f"{n3}.IPE", f"{n4}.SP"], new, invalid, resets,
                (r > 1) & (not clip_mode), params, rate_note=rate_note))

    # -- height (exact, one axis) ---------------------------------------------------------------
    if hgt_sensor is not None:
        sensor = hgt_sensor
        nu = x3["IPD"].reshape(-1, 1)
        r = ratio("SH")
        g, gname, gnotes = params.gate(sensor)
        new = changed_rows(nu, x4["SH"])
        if sensor == "gnss_hgt":
            new = credit_fixes(t, new, gps_fix_us)
        invalid = (r == 0) & (nu[:, 0] == 0)
        # AID_NONE on the ground: the firmware accepts height up to a ratio of 3
        limit = np.where(ss & SS_CONST_POS_MODE, 3.0, 1.0)
        add(_stream(sensor, core, t, nu, r, g, gname, gnotes, "exact", "per_axis", ("D",), "m",
                    n3 + "/" + n4, [f"{n3}.IPD", f"{n4}.SH"], new, invalid, timeout(sensor),
                    r > limit, params, [hgt_note, "rejected where ratio > 1 (> 3 while in "
                    "constant-position mode)"], rate_note=rate_note))

    # -- magnetometer: 3-axis (worst axis) or yaw-only fusion (exact) --------------------------
    mx = np.column_stack([x3["IMX"], x3["IMY"], x3["IMZ"]]).astype(np.float64)
    if not mag_units_scaled:
        mx = mx / 1000.0  # raw mGauss -> Gauss (old logs without FMTU multipliers)
    yaw = np.radians(x3["IYAW"].astype(np.float64)) if "IYAW" in x3 else np.zeros(len(t))
    r = ratio("SM")
    if xs is not None and "MAG_FUSION" in xs:
        mode = xs["MAG_FUSION"].astype(int)
        yaw_mode, mag_mode = mode == 1, mode >= 2
        mode_note = f"mode from {names['S']}.MAG_FUSION (1 yaw, 2/3 3-axis)"
    else:
        mag_mode = np.any(mx != 0, axis=1)
        yaw_mode = ~mag_mode & (yaw != 0)
        mode_note = "yaw-only vs 3-axis fusion inferred per row: IMX..IMZ all 0 means yaw fusion"
    new_m = changed_rows(mx, yaw, x4["SM"])
    g, gname, gnotes = params.gate("mag")
    add(_stream("mag", core, t, mx, r, g, gname, gnotes, "worst_axis", "max_over_axes",
                ("X", "Y", "Z"), "Gauss", n3 + "/" + n4,
                [f"{n3}.IMX", f"{n3}.IMY", f"{n3}.IMZ", f"{n4}.SM"], new_m,
                ~mag_mode | ((r == 0) & np.all(mx == 0, axis=1)), timeout("mag"), r > 1, params,
                [mode_note, "body-frame axes; SM = sqrt(max over axes), the axis is unknown"],
                rate_note=rate_note))
    g, gname, gnotes = params.gate("heading")
    add(_stream("heading", core, t, yaw.reshape(-1, 1), r, g, gname, gnotes, "exact", "per_axis",
                ("yaw",), "rad", n3 + "/" + n4, [f"{n3}.IYAW", f"{n4}.SM"], new_m,
                ~yaw_mode | ((r == 0) & (yaw == 0)), timeout("heading"), r > 1, params,
                [mode_note, "the firmware rejects a failed yaw test only in flight"],
                rate_note=rate_note))

    # -- airspeed (exact) -----------------------------------------------------------------------
    if "IVT" in x3:
        nu = x3["IVT"].reshape(-1, 1).astype(np.float64)
        r = ratio("SVT")
        g, gname, gnotes = params.gate("airspeed")
        new = changed_rows(nu, x4["SVT"])
        rej = r > 1
        if params.prefix == "EK3_":
            rej = rej | ((ss & SS_REJECTING_AIRSPEED) != 0)
        add(_stream("airspeed", core, t, nu, r, g, gname, gnotes, "exact", "per_axis", ("tas",),
                    "m/s", n3 + "/" + n4, [f"{n3}.IVT", f"{n4}.SVT"], new,
                    (r == 0) & (nu[:, 0] == 0), timeout("airspeed"), rej, params,
                    ["SVT = sqrt(tasTestRatio) (the EKF2 documentation's 'tilt' label is wrong)"],
                    rate_note=rate_note))

    # -- optical flow from XKF5 (primary core only) ----------------------------------------------
    if x5 is not None and len(x5) and "NI" in x5 and "FIX" in x5:
        t5 = x5["TimeUS"].astype(np.int64)
        nu = np.column_stack([x5["FIX"], x5["FIY"]]).astype(np.float64)
        if not x5.fmtu_scaled.get("FIX"):
            nu = nu / 1000.0  # logged as 1000 * rad/s
        # NI = min(100 * max(flowTestRatio), 255): already the squared ratio, not a sqrt
        r5 = x5["NI"].astype(np.float64) / 100.0
        g, gname, gnotes = params.gate("optical_flow")
        new = changed_rows(nu, r5)
        sat = r5 >= 2.55
        notes = [f"{names['5']}.NI is 100 x max(flow test ratio), saturating at 2.55"]
        if sat.any():
            notes.append(f"{int(sat.sum())} rows saturated at NI=255: ratio is a lower bound")
        s = _stream("optical_flow", core, t5, nu, r5, g, gname, gnotes, "worst_axis",
                    "max_over_axes", ("X", "Y"), "rad/s", names["5"],
                    [f"{names['5']}.FIX", f"{names['5']}.FIY", f"{names['5']}.NI"], new,
                    (r5 == 0) & np.all(nu == 0, axis=1), np.zeros(len(t5), bool), r5 > 1, params,
                    notes, rate_note=rate_note)
        add(s)
    return out


def gnss_vel_axes(params: dict[str, float], prefix: str) -> tuple[int, str]:
    """Axes pooled in SV: 3 when GPS vertical velocity is used, else 2 (N, E)."""
    if prefix == "EK3_":
        v = int(params.get("EK3_SRC1_VELZ", 3))
        k = 3 if v == 3 else 2
        note = f"EK3_SRC1_VELZ={v}: SV pools {'N, E, D' if k == 3 else 'N, E'}"
    else:
        v = int(params.get("EK2_GPS_TYPE", 0))
        k = 3 if v == 0 else 2
        note = f"EK2_GPS_TYPE={v}: SV pools {'N, E, D' if k == 3 else 'N, E'}"
    if k == 3:
        note += " (assumes the receiver reports vertical velocity; vertical S differs from NE)"
    return k, note


__all__ = ["core_streams", "EkfParams", "VelocityFusionInputs", "velocity_fusion_scale", "apply_velocity_fusion_noise",
           "speed_accuracy_envelope", "nav_acceleration", "height_sensor", "gnss_vel_axes", "changed_rows",
           "implied_variance", "GATES"]
