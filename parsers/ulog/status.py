"""PX4 streams from ``estimator_status`` test ratios alone, and the EKF instance selection.

Many real logs (logger profiles that drop ``estimator_innovation*`` and ``estimator_aid_src_*``)
still carry ``estimator_status`` per EKF instance and ``estimator_selector_status``.  The ratios
of ``estimator_status`` are square roots of NIS/gate^2 and are *not* one sensor's NIS:

* ``vel_test_ratio``: max over the velocity axes (N, E, D) of GNSS velocity (and vision velocity
  when fused); ``pos_test_ratio``: max over N, E; ``mag_test_ratio``: max over the three
  magnetometer axes (3-axis fusion) or the heading ratio; ``hgt_test_ratio``: the height source's
  ratio (v1.14/v1.15: the *mean* of the square roots over the active height sources);
  ``tas``/``beta``/``hagl``: one value each (PX4 ``Ekf::get_innovation_test_status``).
  Under a consistent filter the squared maximum over m axes, times gate^2, is distributed as
  the maximum of m chi2(1) values, so the stream is ``worst_axis`` with ``dim = m`` (mapped to
  an equivalent chi2(1) value by the engine), or ``exact`` when m = 1.
* From PX4 PR #23287 (the release that renamed ``mag_test_ratio`` to ``hdg_test_ratio``) every
  ratio is ``sqrt(|test_ratio_filtered|)``: a low-pass filter (tau 0.5 s) of the *signed* test
  ratio, clamped at +-4.  That is a persistence (bias) indicator: a consistent filter's value
  hovers near 0, and no NIS, no rejection and no chi-square band can be rebuilt from it.  These
  streams are ``filtered``: their exceedances (> 1: the filtered signed ratio stayed beyond the
  gate for about tau) are kept in ``test_ratio``, ``rejected`` stays False, and the record says
  why no verdict is made.

Nothing per axis, no innovation, no innovation variance: whiteness, bias and delay cannot be
evaluated on these streams (the innovation columns are NaN) and the notes say so.
"""

from __future__ import annotations

import numpy as np

from ..model import InnovationStream, Provenance, SelectionHistory

# status field -> candidate sensors: (sensor, control_mode_flags bits meaning "fused", axes in the max)
RATIO_FIELDS = {
    "vel_test_ratio": [("gnss_vel", (2, 44), 3), ("ev_vel", (24,), 3)],
    "pos_test_ratio": [("gnss_pos", (2,), 2), ("ev_pos", (12,), 2)],
    "hgt_test_ratio": [("baro_hgt", (9,), 1), ("gnss_hgt", (11,), 1), ("rng_hgt", (10,), 1),
                       ("ev_hgt", (14,), 1)],
    "mag_test_ratio": [("mag", (5,), 3), ("heading", (4, 13, 22), 1)],
    "hdg_test_ratio": [("mag", (5,), 3), ("heading", (4, 13, 22), 1)],
    "tas_test_ratio": [("airspeed", (19,), 1)],
    "beta_test_ratio": [("sideslip", (15,), 1)],
    "hagl_test_ratio": [("hagl", (), 1)],
}

FILTERED_REASON = (
    "this firmware's estimator_status.{field} is sqrt(|low-pass filtered signed test ratio|) "
    "(tau 0.5 s, PX4 PR #23287): a persistence indicator, not a NIS, so no chi-square verdict, "
    "whiteness, bias or delay can be drawn from it; its exceedances are reported")
WHAT_IS_MISSING = ("test ratio only (no innovation topic logged): no per-axis values, no "
                   "innovation or variance, so no whiteness, bias or delay estimate")


def _bits(flags: np.ndarray | None, bits: tuple[int, ...]) -> np.ndarray | None:
    if flags is None or not bits:
        return None
    out = np.zeros(len(flags), bool)
    for b in bits:
        out |= ((flags >> np.uint64(b)) & np.uint64(1)) == 1
    return out


def status_streams(instance: int, status: dict[str, np.ndarray], params: dict[str, float],
                   sensor_info: dict, gate_of) -> list[InnovationStream]:
    """The ratio streams of one EKF instance's ``estimator_status`` (see the module docstring).

    ``sensor_info`` is the ULog reader's per-sensor table (axes, units, ..., noise, delay
    parameters) and ``gate_of(sensor, params) -> (gate, gate_param)`` its gate lookup.
    """
    t = np.asarray(status.get("timestamp_sample", status["timestamp"]), dtype=np.int64)
    if not len(t):
        return []
    flags = (np.asarray(status["control_mode_flags"]).astype(np.uint64)
             if "control_mode_flags" in status else None)
    filtered = "hdg_test_ratio" in status
    out = []
    for field, candidates in RATIO_FIELDS.items():
        if field not in status:
            continue
        root = np.asarray(status[field], dtype=float)
        present = np.isfinite(root) & (root > 0)   # NaN or exact 0: the source is not in use
        if not present.any():
            continue
        active = {name: _bits(flags, bits) for name, bits, _ in candidates}
        # the sensor behind the ratio: the candidate fused on most rows where the ratio is present
        counts = [(int((a & present).sum()) if a is not None else -1, i)
                  for i, a in enumerate(active.values())]
        best = max(counts)[1] if any(c > 0 for c, _ in counts) else 0
        sensor, _, m = candidates[best]
        mask = present & (active[sensor] if active[sensor] is not None else True)
        notes = [f"estimator_status.{field} (square root) squared; {WHAT_IS_MISSING}"]
        others = [name for name, a in active.items() if name != sensor and a is not None
                  and (a & mask).sum() > 0.1 * mask.sum()] if mask.any() else []
        if others and field != "hgt_test_ratio":
            m += sum(c[2] for c in candidates if c[0] in others)
            notes.append(f"also fused into this ratio: {', '.join(others)}; the maximum is over {m} values")
        elif others:
            notes.append(f"also fused: {', '.join(others)}; this firmware may log the mean of the "
                         "square roots over the height sources (v1.14/v1.15): approximate")
        if m > 1 and not filtered:
            notes.append(f"the ratio is the maximum over {m} axes: compared with the distribution of "
                         f"the maximum of {m} chi2(1) values, mapped to chi2(1)")
        if not mask.any():
            continue
        # estimator_status is a 5 Hz snapshot: an unchanged value is the same fusion, held
        held = np.zeros(len(t), bool)
        held[1:] = root[1:] == root[:-1]
        keep = mask & ~held
        if keep.sum() == 0:
            continue
        r = root[keep] ** 2
        n = int(keep.sum())
        tr = np.full((n, m), np.nan)
        tr[:, 0] = r
        axes, units, _, _, noise, delay = sensor_info[sensor]
        if len(axes) != m:
            axes = tuple(str(i) for i in range(m))
        gate, gate_param = gate_of(sensor, params)
        if filtered:
            kind, rejected = "filtered", np.zeros(n, bool)
            notes.append("exceedances (> 1) of a filtered ratio are sustained one-sided innovations "
                         "beyond the gate, not individual rejected fixes")
        else:
            kind, rejected = ("worst_axis" if m > 1 else "exact"), r > 1.0
        prov = Provenance(topic="estimator_status", fields=[field] + (["control_mode_flags"] if flags is not None
                                                                      else []),
                          notes=notes, dropped_duplicates=int((mask & held).sum()),
                          dropped_invalid=int((~present).sum()))
        out.append(InnovationStream(
            sensor=sensor, instance=instance, time_us=t[keep], innovation=np.full((n, m), np.nan),
            innovation_variance=np.full((n, m), np.nan), test_ratio=tr, gate=gate, fused=~rejected,
            rejected=rejected, axes=tuple(axes), units=units, provenance=prov, nis_kind=kind,
            test_ratio_kind="max_over_axes" if m > 1 else "per_axis", gate_param=gate_param,
            noise_param=noise, delay_param=delay,
            rate_note="estimator_status snapshot (~5 Hz), not every fusion",
            not_evaluable=FILTERED_REASON.format(field=field) if filtered else None,
        ))
    return out


def selector_history(sel: dict[str, np.ndarray] | None, start_us: int) -> SelectionHistory | None:
    """The PX4 selector's view (``estimator_selector_status``) as a :class:`SelectionHistory`."""
    if sel is None or "primary_instance" not in sel or not len(sel["primary_instance"]):
        return None

    def matrix(base):
        cols = sorted((int(k[len(base) + 1:-1]), k) for k in sel if k.startswith(base + "["))
        if not cols:
            return None
        return np.column_stack([np.asarray(sel[k], dtype=float) for _, k in cols])

    avail = np.asarray(sel.get("instances_available", []), dtype=int)
    healthy = matrix("healthy")
    return SelectionHistory(
        time_us=np.asarray(sel["timestamp"], dtype=np.int64),
        primary=np.asarray(sel["primary_instance"], dtype=int),
        source="estimator_selector_status", combined_test_ratio=matrix("combined_test_ratio"),
        relative_test_ratio=matrix("relative_test_ratio"),
        healthy=None if healthy is None else healthy > 0,
        changed_count=(np.asarray(sel["instance_changed_count"], dtype=int)
                       if "instance_changed_count" in sel else None),
        instances_available=int(avail.max()) if len(avail) else None,
    )
