"""Every threshold of the rules, in one table; the rule docs quote it.

A diagnosis needs significance (at the stream's alpha) AND an effect at least this large, so a
large, well-logged healthy flight is not flagged for a significant but harmless deviation.
Docstrings of checks write ``${NAME}`` for a value of :data:`QUOTED`; :func:`auditor.checks.register`
fills them in, so ``docs/rules.md`` and ``ekf-audit explain`` can never disagree with the code.
"""

from __future__ import annotations

from ..engine import AuditConfig

#: test families sharing a stream's alpha (Bonferroni): whiteness, bias, drift, delay, lever arm
FAMILIES = 5

# LOG0xx data quality
MAX_DECIMATED_HZ = 4.0   # streams logged slower than this are reported as decimated (LOG004)

# EKF2xx whiteness
MIN_RHO = 0.3            # largest |autocorrelation| for non_white ...
MIN_TAU_INT = 4.0        # ... or integrated autocorrelation time N/N_eff (slow tail of small rho)
MIN_RHO_FLAGGED = 0.5    # when the NIS verdict already flags the stream, a wrong gain colours mildly
MIN_VARIANCE_RATIO = AuditConfig.min_effect   # variance of VR_HORIZON_S sums over what S claims (like NIS)
VR_HORIZON_S = 5.0       # sums of this many seconds of innovations: longer than a fix interval, shorter than a leg
MAX_NOISE_FACTOR = 3.0   # cap on a suggested process-noise scale factor (EKF201, EKF601)

# EKF3xx bias and drift
MIN_BIAS_SIGMA = 0.3     # |mean| / typical sqrt(S)
MIN_DRIFT_SIGMA = 1.0    # fitted change over the flight / typical sqrt(S)
MIN_BIAS_ROWS = 30       # fewer rows outside glitch bursts: no bias or drift test

MIN_HEADING_ERROR_DEG = 2.5    # compass heading error reported (EKF303): a good calibration leaves 1-2 deg
ORIENTATION_ERROR_DEG = 20.0   # beyond this the compass is more likely mounted rotated than mis-calibrated
HEADING_HIGHPASS_S = 12.0      # high-pass of the velocity method: longer than a turn, shorter than accel-bias drift
GSF_BLOCK_S = 20.0             # batch length of the GSF-yaw comparison: twice a GSF's error correlation time
MIN_HEIGHT_DRIFT_M_S = 0.01    # height-source drift reported (EKF304): slower is what GNSS height wanders ...
MIN_HEIGHT_CHANGE_M = 1.0      # ... and it must move the height by this much over the flight

# EKF4xx gating and glitches
MAX_GLITCH_FRACTION = 0.25   # outliers beyond this share (of samples, and of the flight) are the stream, not glitches
BURST_MERGE_S = 1.0          # outliers closer than this are one burst; also the guard around a burst
REJECTION_MERGE_S = 1.0      # rejections closer than this (or 3 samples) are one interval
MIN_REJECTION_FRACTION = 0.02    # in-air rejection rate below this is never a finding ...
MIN_REJECTION_EXCESS = 3.0       # ... nor below this multiple of the gate's chance rate
MAX_LISTED_REJECTIONS = 1000     # rejected samples listed one by one in the record (then truncated)

# EKF5xx timing and geometry
MIN_DELAY_S = 0.040      # smaller delays are within what the estimator resolves on a short flight
MAX_DELAY_SHIFT_S = 0.6  # delays searched in [-this, +this]
DELAY_STEP_S = 0.02      # search grid of the delay
# moving average removed before the delay alignment. Yaw: a centred average removes the ramp of a
# constant-rate turn, so the delay shows only at the turn's ends within half a window; 30 s keeps
# most turns (simulated heading: seed-to-seed spread 28 ms, 45 ms at 12 s) while the
# gyro-integrated heading's drift (bias x time) is still removed
HIGHPASS_S = {"velocity": 6.0, "yaw": 30.0}
DELAY_BOOTSTRAP = 200    # bootstrap replicates of the delay interval
DELAY_BLOCK_S = 4.0      # bootstrap block length of the delay interval: residuals decorrelate within 1-2 s
MIN_YAW_DELAY_RATE_HZ = 5.0   # heading logged slower than this: its delay is not estimable (samples 200+ ms apart)
#: high-pass of the lever-arm refit (EKF502), s: a turn's lever-arm signature rotates with the
#: heading (period 12-36 s), which the delay's 6 s window mostly removes. Simulated 90 s flights,
#: 0.6 m forward, 20 seeds at full rate: 6 s -> spread 0.27 m, found on 4; 15 s -> 0.21 m, 7; 30 s ->
#: 0.19 m but biased low (0.55 m mean), 6; healthy flights 0/20 in every format at 15 s
LEVER_HIGHPASS_S = 15.0
#: high-pass of the lever-arm fit on GNSS position (EKF502), s: the IMU-propagated position (the
#: acceleration integrated twice) drifts beyond it. Simulated 90 s healthy flights, 20 seeds: the
#: residual is at the 0.5 m noise at 6 s, 0.5-0.73 m at 15 s, 0.74-1.6 m at 30 s; at 10 s the
#: position's own offset spread is 0.26-0.9 m (median 0.5 m), rms of estimate / sd 0.83 / 0.67
#: (x / y, 40 seeds); a body-frame accelerometer-bias nuisance (its double integral) did not
#: help: 0.38 m at 10 s but rms 1.28, 0.75 m at 30 s
LEVER_POS_HIGHPASS_S = 10.0
MIN_LEVER_M = 0.2        # smallest antenna offset reported

# EKF9xx root cause
MIN_SHARED_R = 0.2       # baro / GNSS vertical-velocity innovation correlation that is a shared state error
SHARED_ALPHA = 0.01      # level of the shared-error test (Fisher z with Bartlett's n_eff)
#: the baro is compared with the mean GNSS vertical-velocity innovation over this many past seconds: a
#: height error is the velocity error accumulated until the baro's slow corrections remove it. The
#: lagged correlation of the two on unmodelled-dynamics flights stays near its peak from 0 to 3 s
#: (20 seeds, every format); 3 s of the same innovations found the shared error on 20/20 flights at
#: ULog 2 Hz against 10/20 with the current sample alone, and on none of the 80 flights per format where a
#: baro fault of its own (over/underconfident, drifting) or an honest baro was flown on the same path
SHARED_MEMORY_S = 3.0

# EKF6xx NEES
NEES_UNSEEN_FACTOR = 3.0  # NEES ratio above this multiple of the NIS ratio: "a direction no sensor sees"

#: the values the rule docs quote, as text (``${MIN_DELAY_MS}`` in a check's docstring)
QUOTED = {
    "MIN_EFFECT": f"{AuditConfig.min_effect:g}", "MAX_DECIMATED_HZ": f"{MAX_DECIMATED_HZ:g}",
    "FAMILY_ALPHA_PCT": f"{100 * AuditConfig.family_alpha:g}",
    "MIN_RHO": f"{MIN_RHO:g}", "MIN_TAU_INT": f"{MIN_TAU_INT:g}", "MIN_RHO_FLAGGED": f"{MIN_RHO_FLAGGED:g}",
    "MAX_NOISE_FACTOR": f"{MAX_NOISE_FACTOR:g}", "MIN_VARIANCE_RATIO": f"{MIN_VARIANCE_RATIO:g}",
    "VR_HORIZON_S": f"{VR_HORIZON_S:g}",
    "MIN_BIAS_SIGMA": f"{MIN_BIAS_SIGMA:g}", "MIN_DRIFT_SIGMA": f"{MIN_DRIFT_SIGMA:g}",
    "MAX_GLITCH_PCT": f"{100 * MAX_GLITCH_FRACTION:g}", "BURST_MERGE_S": f"{BURST_MERGE_S:g}",
    "REJECTION_MERGE_S": f"{REJECTION_MERGE_S:g}", "MIN_REJECTION_PCT": f"{100 * MIN_REJECTION_FRACTION:g}",
    "MIN_REJECTION_EXCESS": f"{MIN_REJECTION_EXCESS:g}", "MAX_LISTED_REJECTIONS": f"{MAX_LISTED_REJECTIONS}",
    "MIN_DELAY_MS": f"{1000 * MIN_DELAY_S:g}", "MAX_DELAY_SHIFT_S": f"{MAX_DELAY_SHIFT_S:g}",
    "HIGHPASS_VELOCITY_S": f"{HIGHPASS_S['velocity']:g}", "HIGHPASS_YAW_S": f"{HIGHPASS_S['yaw']:g}",
    "MIN_LEVER_M": f"{MIN_LEVER_M:g}", "LEVER_HIGHPASS_S": f"{LEVER_HIGHPASS_S:g}",
    "LEVER_POS_HIGHPASS_S": f"{LEVER_POS_HIGHPASS_S:g}", "NEES_UNSEEN_FACTOR": f"{NEES_UNSEEN_FACTOR:g}",
    "DELAY_BLOCK_S": f"{DELAY_BLOCK_S:g}", "MIN_YAW_DELAY_RATE_HZ": f"{MIN_YAW_DELAY_RATE_HZ:g}",
    "MIN_HEADING_ERROR_DEG": f"{MIN_HEADING_ERROR_DEG:g}", "ORIENTATION_ERROR_DEG": f"{ORIENTATION_ERROR_DEG:g}",
    "HEADING_HIGHPASS_S": f"{HEADING_HIGHPASS_S:g}", "GSF_BLOCK_S": f"{GSF_BLOCK_S:g}",
    "MIN_HEIGHT_DRIFT_M_S": f"{MIN_HEIGHT_DRIFT_M_S:g}", "MIN_HEIGHT_CHANGE_M": f"{MIN_HEIGHT_CHANGE_M:g}",
    "MIN_SHARED_R": f"{MIN_SHARED_R:g}", "SHARED_ALPHA_PCT": f"{100 * SHARED_ALPHA:g}",
    "SHARED_MEMORY_S": f"{SHARED_MEMORY_S:g}",
}
