"""PX4 ULog parsing (parsers.ulog) on every real PX4 log in shared/real_logs."""

import numpy as np
import pytest
from conftest import REPO, real_log_path, real_logs, ulog_messages

from auditor.stats.consistency import nis_per_axis
from parsers import LogError, open_log

PX4_LOGS = real_logs((".ulg",))

# Streams each log must yield (instance, sensor), from MANIFEST.md and the logs' own topics.
EXPECTED = {
    "flight-review-rs__ekf_failure.ulg": {(0, "gnss_pos"), (0, "gnss_vel"), (0, "gnss_hgt"), (0, "baro_hgt"),
                                          (0, "mag"), (0, "gravity")},
    "flight-review-rs__battery_brownout.ulg": {(0, "baro_hgt"), (1, "baro_hgt"), (0, "ev_pos"), (1, "ev_pos"),
                                               (0, "heading")},
    "px4-ulog-rs__corrupt_unregistered_msg_id.ulg": {(0, "gnss_pos"), (0, "gnss_vel"), (0, "baro_hgt"), (0, "mag")},
    # mag is logged but never fused (cs_mag_3d false): dropped, as it must not be audited
    "px4-ulog-rs__corrupt_actuator_armed_wrong_size.ulg": {(0, "baro_hgt"), (1, "baro_hgt"), (0, "heading"),
                                                           (1, "heading")},
    "px4ulogtests__14_19_29.ulg": {(0, "gnss_pos"), (0, "gnss_vel"), (0, "baro_hgt"), (0, "heading")},
    "pyulog__sample_log_small.ulg": {(0, "baro_hgt"), (0, "heading")},  # GNSS never fused on this bench
    "pyulog__sample_logging_tagged_and_default_params.ulg": {(i, s) for i in range(3) for s in ("baro_hgt", "heading")},
    "pyulog__sample.ulg": {(0, "hagl")},
}
SOURCE = {  # which generation each log is read through
    "flight-review-rs__ekf_failure.ulg": "estimator_aid_src_gnss_pos",
    "px4ulogtests__14_19_29.ulg": "ekf2_innovations",
    "pyulog__sample_log_small.ulg": "estimator_innovations",
}


@pytest.mark.skipif(not PX4_LOGS, reason="shared/real_logs not found")
@pytest.mark.parametrize("name", PX4_LOGS)
def test_every_px4_log_opens_with_expected_streams(name, logs):
    log = logs(name)
    assert log.format == "ulog" and log.autopilot == "PX4" and log.sha256 and len(log.sha256) == 64
    keys = {s.key for s in log.streams}
    assert EXPECTED.get(name, set()) <= keys, f"missing {EXPECTED[name] - keys}"
    for s in log.streams:
        assert s.innovation.shape == s.innovation_variance.shape == s.test_ratio.shape == (s.n, s.dim)
        assert len(s.axes) == s.dim and s.fused.shape == s.rejected.shape == (s.n,)
        assert np.all(np.diff(s.time_us) >= 0) or s.provenance.topic == "ekf2_innovations"
        assert s.provenance.topic and s.provenance.fields
    if name in SOURCE:
        assert any(s.provenance.topic == SOURCE[name] for s in log.streams)


@pytest.mark.skipif(not PX4_LOGS, reason="shared/real_logs not found")
@pytest.mark.parametrize("name", PX4_LOGS)
def test_nis_equals_test_ratio_times_gate_squared(name, logs):
    """Where PX4 logs its own per-axis test ratio with the innovation, NIS_i = test_ratio_i * gate^2.

    The firmware's known exceptions (px4-ulog.md, section 0.7) stay visible as mismatches: the baro
    ground-effect dead zone zeroes the logged innovation after the test, and with bad vertical
    accelerometer data the innovation is clipped to +-gate*sigma (NIS exactly gate^2) and fused.
    The 3-axis magnetometer is fused axis by axis, its logged variances and ratios a few percent apart.
    Snapshot topics (estimator_innovations) are checked in the mismatch check, not here: the logger
    may take the three topics from different EKF updates.
    """
    log = logs(name)
    checked = agreed = 0
    for s in log.streams:
        if s.test_ratio_kind != "per_axis" or s.gate is None or not s.provenance.topic.startswith("estimator_aid"):
            continue
        nis = nis_per_axis(s.innovation, s.innovation_variance)
        expected = s.test_ratio * s.gate**2
        ok = np.isfinite(expected) & (expected > 1e-6)
        if not ok.any():
            continue
        close = np.isclose(nis[ok], expected[ok], rtol=5e-2 if s.sensor == "mag" else 5e-3)
        clipped = np.isclose(nis[ok], s.gate**2, rtol=1e-4) & (expected[ok] > s.gate**2)
        dead_zone = (s.sensor == "baro_hgt") & (nis[ok] == 0)
        assert (close | clipped | dead_zone).mean() > 0.95, f"{s.sensor}/{s.instance}"
        checked += ok.sum()
        agreed += (close | clipped | dead_zone).sum()
    if name in ("flight-review-rs__ekf_failure.ulg", "px4-ulog-rs__corrupt_unregistered_msg_id.ulg"):
        assert checked > 500 and agreed / checked > 0.95


def test_multi_ekf_sitl_log_has_three_instances(logs):
    log = logs("pyulog__sample_logging_tagged_and_default_params.ulg")
    assert log.instances == [0, 1, 2]
    assert set(log.states) == {0, 1, 2}
    assert log.truth is not None and log.truth.position_ned.shape[1] == 3
    assert log.primary[0][1] == 0


def test_attitude_and_gsf_yaw(logs):
    """estimator_states' quaternion is the attitude (unit norm; yaw from it); yaw_estimator_status
    is the compass-free GSF heading (rad), held onto the states' times where it was valid."""
    st = logs("flight-review-rs__ekf_failure.ulg").states[0]
    np.testing.assert_allclose(np.linalg.norm(st.attitude, axis=1), 1.0, atol=1e-3)
    ok = np.isfinite(st.gsf_yaw)
    assert 0.5 < ok.mean() < 1.0 and np.all(st.gsf_yaw_var[ok] > 0)
    assert np.all(np.abs(st.gsf_yaw[ok]) <= np.pi + 1e-6)
    assert np.median(np.degrees(np.abs(np.angle(np.exp(1j * (st.gsf_yaw[ok] - st.yaw[ok])))))) < 20
    assert logs("flight-review-rs__battery_brownout.ulg").states[0].gsf_yaw is None   # not logged
    # the oldest estimator_status holds no quaternion in states[0:4]: neither attitude nor yaw
    old = logs("pyulog__sample.ulg").states[0]
    assert old.attitude is None and old.yaw is None


def test_aid_src_dedup_resets_and_flags(logs):
    log = logs("flight-review-rs__ekf_failure.ulg")
    gnss_pos = log.stream("gnss_pos", 0)
    assert gnss_pos.provenance.topic == "estimator_aid_src_gnss_pos"
    assert len(np.unique(gnss_pos.time_us)) == gnss_pos.n  # one row per timestamp_sample
    assert gnss_pos.rejected.sum() > 0 and (gnss_pos.fused | gnss_pos.rejected).all()
    hgt = log.stream("gnss_hgt", 0)
    assert hgt.provenance.dropped_resets >= 1  # zero innovation with variance = observation variance
    assert gnss_pos.gate_param == "EKF2_GPS_P_GATE" and gnss_pos.gate == log.parameters["EKF2_GPS_P_GATE"]
    assert log.in_air and log.in_air_source == "vehicle_land_detected.landed"
    assert log.motion is not None and log.motion.velocity_ned.shape[1] == 3


def test_inactive_sources_are_dropped(logs):
    """The magnetometer of an indoor vision flight is not fused: no stream is made of it."""
    log = logs("flight-review-rs__battery_brownout.ulg")
    assert log.stream("mag", 0) is None


def test_legacy_ekf2_innovations_use_estimator_status_ratios(logs):
    log = logs("px4ulogtests__14_19_29.ulg")
    vel = log.stream("gnss_vel", 0)
    assert vel.test_ratio_kind == "max_over_axes" and np.isnan(vel.test_ratio[:, 1:]).all()
    # the sqrt ratio of estimator_status is max over axes: squared and times gate^2 it bounds every axis' NIS
    nis = nis_per_axis(vel.innovation, vel.innovation_variance).max(axis=1)
    ok = np.isfinite(vel.test_ratio[:, 0]) & (nis > 1e-4)
    np.testing.assert_allclose(nis[ok], vel.test_ratio[ok, 0] * vel.gate**2, rtol=1e-3)
    assert log.truth is not None and log.firmware.startswith("PX4 v1.7.3")


@pytest.mark.parametrize("name", ["px4-ulog-rs__corrupt_actuator_armed_wrong_size.ulg",
                                  "px4-ulog-rs__corrupt_unregistered_msg_id.ulg"])
def test_corrupt_logs_open_with_a_warning(name, logs):
    log = logs(name)
    assert any("corrupt" in w for w in log.warnings)


def test_the_planted_corruption_is_found_where_it_is(logs):
    """The two fixtures' corruptions (px4-ulog-rs: an unregistered msg id, a wrong-size message) are
    reported once each with their byte offset, checked against a plain message walk."""
    from conftest import ulog_messages
    for name, why in [("px4-ulog-rs__corrupt_unregistered_msg_id.ulg", "msg_id 32812 with no subscription"),
                      ("px4-ulog-rs__corrupt_actuator_armed_wrong_size.ulg", "a size that is not its topic's")]:
        note = [w for w in logs(name).warnings if "damaged record(s) skipped" in w]
        assert len(note) == 1 and why in note[0], note
        at = int(note[0].split("the first at byte ")[1].split()[0])
        raw = real_log_path(name).read_bytes()
        assert (at, ord("D")) in {(p, t) for p, t, _ in ulog_messages(raw)}   # a real message header
        if "32812" in why:
            assert raw[at + 3] | raw[at + 4] << 8 == 32812


def test_truncated_and_broken_ulogs(tmp_path):
    src = real_log_path("flight-review-rs__ekf_failure.ulg").read_bytes()
    half = tmp_path / "half.ulg"
    half.write_bytes(src[: len(src) // 2])
    log = open_log(half)  # a truncated flight still yields what was written before the cut
    assert log.stream("gnss_pos", 0) is not None
    header_only = tmp_path / "header.ulg"
    header_only.write_bytes(src[:3000])
    try:
        log = open_log(header_only)
        assert not log.streams and any("no estimator innovation topic" in w for w in log.warnings)
    except LogError as exc:
        assert "header.ulg" in str(exc) and "\n" not in str(exc)
    for content, problem in [(b"", "empty file"), (b"hello world\n", "not a PX4 ULog, ArduPilot DataFlash or MAVLink telemetry")]:
        p = tmp_path / "bad.ulg"
        p.write_bytes(content)
        with pytest.raises(LogError, match=problem):
            open_log(p)


def _streams_equal(a, b):
    assert [s.key for s in a.streams] == [s.key for s in b.streams]
    for x, y in zip(a.streams, b.streams):
        np.testing.assert_array_equal(x.time_us, y.time_us)
        np.testing.assert_array_equal(x.innovation, y.innovation)
        np.testing.assert_array_equal(x.innovation_variance, y.innovation_variance)
        np.testing.assert_array_equal(x.test_ratio, y.test_ratio)
        np.testing.assert_array_equal(x.rejected, y.rejected)


@pytest.mark.parametrize("name", ["flight-review-rs__ekf_failure.ulg", "px4ulogtests__14_19_29.ulg"])
def test_pyulog_fallback_gives_the_same_flight(name, monkeypatch):
    """The pyulog path (taken when the fast reader declares a layout unsupported) yields the same
    model as the fast reader, and says that pyulog read the file."""
    import parsers.ulog.reader as reader
    path = real_log_path(name)
    fast = open_log(path)

    def unsupported(*args, **kwargs):
        raise reader.ULogReaderUnsupported("forced by the test")
    monkeypatch.setattr(reader, "read_ulog_topics", unsupported)
    slow = open_log(path)
    assert any("read with pyulog" in w and "forced by the test" in w for w in slow.warnings)
    assert not any("read with pyulog" in w for w in fast.warnings)
    _streams_equal(fast, slow)
    assert fast.parameters == slow.parameters and fast.in_air == slow.in_air


def test_appended_data_goes_to_pyulog(tmp_path):
    """A real 'data appended' ULog (FLAG_BITS incompat bit 0 with an offset) is declined by the fast
    reader and read by pyulog, end to end through open_log."""
    raw = bytearray(real_log_path("flight-review-rs__ekf_failure.ulg").read_bytes())
    assert raw[16 + 2] == ord("B")
    raw[16 + 3 + 8] |= 1
    raw[16 + 3 + 16:16 + 3 + 24] = (len(raw) - 1000).to_bytes(8, "little")
    p = tmp_path / "appended.ulg"
    p.write_bytes(bytes(raw))
    log = open_log(p)
    assert any("read with pyulog" in w and "appended" in w for w in log.warnings)
    assert log.stream("gnss_pos", 0) is not None


def test_a_reader_bug_is_reported_not_hidden(monkeypatch):
    """An unexpected exception inside the fast reader is a LogError naming it as a reader bug, not a
    silent (slow) pyulog fallback."""
    import parsers.ulog.reader as reader
    path = real_log_path("flight-review-rs__ekf_failure.ulg")

    def bug(*args, **kwargs):
        raise TypeError("something the reader did not expect")
    monkeypatch.setattr(reader, "read_ulog_topics", bug)
    with pytest.raises(LogError, match="internal error in the ULog reader .TypeError: something"):
        open_log(path)


def _alarm(seconds):
    """Fail (instead of hanging the suite) if the block runs longer than ``seconds``."""
    import contextlib
    import signal

    @contextlib.contextmanager
    def guard():
        def boom(*_):
            raise AssertionError(f"still running after {seconds} s: endless loop")
        old = signal.signal(signal.SIGALRM, boom)
        signal.alarm(seconds)
        try:
            yield
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, old)
    return guard()


def test_definitions_walk_ends_on_an_oversized_message(tmp_path):
    """Near the end of the definitions, a message of unknown type 0 declares more bytes than are
    left: the short read then seeked back (relative seek(-2 - size)) to an earlier message, and the
    reader walked the same chain forever (or, landing before the file start, failed with OSError 22).
    The size here is chosen so that the old seek lands exactly on the 200th format message."""
    head = real_log_path("flight-review-rs__ekf_failure.ulg").read_bytes()[:16]
    msgs, starts = b"", []
    for i in range(300):
        body = b"topic_%03d:uint64_t timestamp;float x;" % i
        starts.append(16 + len(msgs))
        msgs += len(body).to_bytes(2, "little") + b"F" + body
    at, left = 16 + len(msgs), 100
    size = at + 1 + left - starts[200]        # at + 3 + left - 2 - size == starts[200]
    p = tmp_path / "oversized.ulg"
    p.write_bytes(head + msgs + size.to_bytes(2, "little") + b"\x00" + bytes(left))
    with _alarm(30), pytest.raises(LogError) as exc:     # definitions only: no flight to audit
        open_log(p)
    assert "no data records" in str(exc.value)
    assert f"damaged record(s) skipped, the first at byte {at}" in str(exc.value)


def test_ulog_head_then_random_bytes_terminates(tmp_path):
    rng = np.random.default_rng(5)
    head = real_log_path("pyulog__sample_log_small.ulg").read_bytes()[:16]
    for i in range(20):
        p = tmp_path / f"random{i}.ulg"
        p.write_bytes(head + rng.integers(0, 256, 20_000, dtype=np.uint8).tobytes())
        with _alarm(30):
            try:
                open_log(p)
            except LogError as exc:
                assert str(exc).startswith(str(p)) and str(exc).isprintable()


def test_block_with_subscriptions_written_twice(tmp_path):
    """A block holding subscriptions and data written twice: the repeated subscriptions change
    nothing (no fallback to pyulog, which walks such a file byte by byte), the repeated rows go back in
    time and are dropped, and the flight is the original one."""
    src = real_log_path("flight-review-rs__ekf_failure.ulg")
    raw = src.read_bytes()
    msgs = ulog_messages(raw)
    adds = [p for p, t, _ in msgs if t == ord("A")]
    a = adds[0]
    b = next(p for p, _, _ in msgs if p > adds[-1] + 50_000)   # a message boundary after them
    p = tmp_path / "twice.ulg"
    p.write_bytes(raw[:b] + raw[a:b] + raw[b:])
    log = open_log(p)
    assert not any("pyulog" in w for w in log.warnings)
    assert any("time stamps that repeat, go backwards" in w for w in log.warnings)
    _streams_equal(log, open_log(src))


def test_a_second_recording_ends_the_ulog_read(tmp_path):
    """Two ULogs in one file (a reboot): the second one's subscriptions re-use the message ids for
    other topics; the first flight is read as it is alone and the warning names the byte."""
    first = real_log_path("flight-review-rs__ekf_failure.ulg").read_bytes()
    second = real_log_path("px4-ulog-rs__corrupt_unregistered_msg_id.ulg").read_bytes()
    p = tmp_path / "two.ulg"
    p.write_bytes(first + second)
    log = open_log(p)
    _streams_equal(log, open_log(real_log_path("flight-review-rs__ekf_failure.ulg")))
    assert any("damaged record(s) skipped" in w for w in log.warnings), log.warnings


@pytest.mark.parametrize("keep", [16, 3000])
def test_ulog_cut_before_any_data_is_an_error(tmp_path, keep):
    """A ULog that ends in its header (16 bytes) or its definitions (3 kB of a 1 MB flight) holds no
    flight: one LogError line, not an empty 'warn' audit."""
    cut = tmp_path / "cut.ulg"
    cut.write_bytes((REPO / "sample_logs" / "sim_healthy.ulg").read_bytes()[:keep])
    with pytest.raises(LogError, match=r"cut\.ulg: no data records"):
        open_log(cut)


def test_topic_whose_timestamp_field_is_damaged_is_ignored_with_a_warning(tmp_path):
    """A format definition whose 'timestamp' field name is damaged (found by fuzzing: a KeyError
    deep in the stream builder, reported as an internal parser error) drops that topic, says so,
    and keeps the other streams."""
    src = REPO / "sample_logs" / "flight-review-rs__ekf_failure.ulg"
    data = src.read_bytes()
    key = b"estimator_aid_src_baro_hgt:uint64_t timestamp;"
    assert data.count(key) == 1
    bad = tmp_path / "damaged.ulg"
    bad.write_bytes(data.replace(key, b"estimator_aid_src_baro_hgt:uint64_t timestamX;"))   # same length
    good, log = open_log(src), open_log(bad)
    assert any("without a timestamp field" in w and "estimator_aid_src_baro_hgt" in w for w in log.warnings)
    kept = {(s.sensor, s.instance) for s in log.streams}
    assert {("gnss_vel", 0), ("gnss_pos", 0)} <= kept and len(kept) >= len(good.streams) - 2


def test_stream_whose_field_is_damaged_is_skipped_with_a_warning(tmp_path):
    """A damaged field name inside a used topic (fuzzing: KeyError 'innovation_variance[0]', an
    internal parser error) loses that stream only, with a warning naming the topic and the field."""
    src = REPO / "sample_logs" / "flight-review-rs__ekf_failure.ulg"
    data = src.read_bytes()
    key = b"estimator_aid_src_gnss_vel:uint64_t timestamp;uint64_t timestamp_sample;uint64_t time_last_fuse;" \
          b"uint32_t device_id;float[3] observation;float[3] observation_variance;float[3] innovation;" \
          b"float[3] innovation_filtered;float[3] innovation_variance;"
    assert data.count(key) == 1
    bad = tmp_path / "damaged.ulg"
    bad.write_bytes(data.replace(key, key[:-len(b"variance;")] + b"variancX;"))   # same length
    good, log = open_log(src), open_log(bad)
    assert any("estimator_aid_src_gnss_vel" in w and "innovation_variance" in w and "damaged" in w
               for w in log.warnings)
    kept = {(s.sensor, s.instance) for s in log.streams}
    assert ("gnss_pos", 0) in kept and len(kept) >= len(good.streams) - 2
