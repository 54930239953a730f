"""Synthetic innovation streams with known statistics (numpy draws with a chosen S scale), for the
engine and rule tests: innovations drawn with variance S_true, the logged S is S_true / scale."""

from __future__ import annotations

import numpy as np

from auditor import audit
from parsers.model import FlightLog, InnovationStream, Provenance


def synthetic_stream(rng, n, dim, scale, sensor="gnss_pos", instance=0, rate_hz=5.0):
    """Innovations drawn with variance S_true; the logged S is S_true / scale (scale 9: S under-claimed 9x)."""
    t = (np.arange(n) * (1e6 / rate_hz)).astype(np.int64) + 1_000_000
    s_true = rng.uniform(0.2, 2.0, size=(n, dim))
    innov = rng.normal(size=(n, dim)) * np.sqrt(s_true)
    logged_s = s_true / scale
    gate = 5.0
    ratio = innov**2 / (gate**2 * logged_s)
    rejected = ratio.max(axis=1) > 1
    return InnovationStream(
        sensor=sensor, instance=instance, time_us=t, innovation=innov, innovation_variance=logged_s,
        test_ratio=ratio, gate=gate, fused=~rejected, rejected=rejected, axes=tuple("NED"[:dim]), units="m",
        provenance=Provenance("synthetic", ["innovation"]), gate_param="EKF2_GPS_P_GATE",
        noise_param="EKF2_GPS_P_NOISE", delay_param="EKF2_GPS_DELAY")


def synthetic_log(streams, in_air=None):
    """A PX4-like FlightLog holding ``streams``, in air throughout unless ``in_air`` says otherwise."""
    end = max(int(s.time_us[-1]) for s in streams) + 1_000_000
    return FlightLog(path="synthetic.ulg", format="ulog", autopilot="PX4", firmware="synthetic", vehicle="test",
                     start_us=0, end_us=end, sha256="0" * 64, streams=streams,
                     in_air=in_air if in_air is not None else [(0, end)], in_air_source="test",
                     parameters={"EKF2_GPS_P_NOISE": 0.5, "EKF2_GPS_P_GATE": 5.0}, primary=[(0, 0)])


def verdict_of(scale, seed=0, n=2000, dim=2):
    """(report dict, its one sensor record) of a GNSS-position stream whose S is off by ``scale``."""
    rng = np.random.default_rng(seed)
    report = audit(synthetic_log([synthetic_stream(rng, n, dim, scale)])).to_dict()
    return report, report["sensors"][0]
