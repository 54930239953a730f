"""Rerun timelines: write .rrd files and read them back with rerun's own reader.

No display is needed: everything goes through ``write_rrd`` / files, and the viewer paths are
exercised only where they must fall back (no display) or serve on localhost (web).
"""

from __future__ import annotations

import os
import subprocess
import sys
import urllib.request

import numpy as np
import pytest

import pyarrow as pa
from rerun.chunk import RrdReader

from conftest import REPO, real_log_path
from auditor import evaluate
from auditor.report.result import Finding, Fix
from auditor.stats.consistency import chi2_band, nis, window_bands
from auditor.timeline import build_recording, write_rrd
from auditor.timeline import paths as P
from parsers.model import Event, FlightLog, InnovationStream, Motion, Provenance



# ----------------------------------------------------------------------------------------------
# a hand-built flight: two EKF instances, 3-axis and 1-axis sensors, rejections, events
# ----------------------------------------------------------------------------------------------

def _stream(sensor, instance, n, k, rate_hz, seed, gate=5.0, axes=None, reject_every=0,
            test_ratio_kind="per_axis", t0_us=2_000_000):
    rng = np.random.default_rng(seed)
    t = t0_us + (np.arange(n) * (1e6 / rate_hz)).astype(np.int64) + instance * 137
    var = np.full((n, k), 0.25) * (1 + 0.1 * np.sin(np.arange(n) / 50.0))[:, None]
    innov = rng.normal(size=(n, k)) * np.sqrt(var)
    if instance == 1:
        innov[n // 3: n // 3 + 20] += 8.0  # a burst
    tr = innov**2 / (gate**2 * var)
    rejected = np.zeros(n, bool)
    if reject_every:
        rejected[::reject_every] = True
        innov[rejected] = 3.0 * gate * np.sqrt(var[rejected])  # test ratio 9
        tr = innov**2 / (gate**2 * var)
    if test_ratio_kind == "max_over_axes":
        tr = np.column_stack([tr.max(axis=1)] + [np.full(n, np.nan)] * (k - 1))
    return InnovationStream(
        sensor=sensor, instance=instance, time_us=t, innovation=innov, innovation_variance=var,
        test_ratio=tr, gate=gate, fused=~rejected, rejected=rejected,
        axes=axes or tuple("NED"[:k]) if k <= 3 else tuple(f"a{i}" for i in range(k)),
        units="m/s", provenance=Provenance(topic="synthetic", fields=[]),
        test_ratio_kind=test_ratio_kind)


def synthetic_log(path="synthetic.ulg") -> FlightLog:
    streams = [
        _stream("gnss_vel", 0, 3000, 3, 10.0, 1, reject_every=97),
        _stream("gnss_vel", 1, 3000, 3, 10.0, 2, reject_every=0),
        _stream("baro_hgt", 0, 6000, 1, 20.0, 3, axes=("D",), reject_every=501),
        _stream("mag", 1, 2000, 3, 7.0, 4, axes=("x", "y", "z"), reject_every=250,
                test_ratio_kind="max_over_axes"),
    ]
    streams[2].units = "m"
    # one NaN variance row: must be dropped from sigma/NIS, not crash
    streams[2].innovation_variance[10] = np.nan
    tm = 2_000_000 + np.arange(3000, dtype=np.int64) * 100_000
    vel = np.column_stack([np.sin(tm / 1e7) * 5, np.cos(tm / 1e7) * 5, np.zeros(len(tm))])
    motion = Motion(time_us=tm, velocity_ned=vel, angular_rate=np.tile([0.0, 0.0, 0.1], (len(tm), 1)),
                    angular_rate_time_us=tm, source="synthetic")
    return FlightLog(
        path=path, format="ulog", autopilot="PX4", firmware="v1.15.0", vehicle="quad",
        start_us=1_000_000, end_us=302_000_000, sha256="ab" * 32, streams=streams,
        in_air=[(20_000_000, 280_000_000)], in_air_source="synthetic", parameters={},
        primary=[(1_000_000, 0), (150_000_000, 1)], motion=motion,
        events=[Event(150_000_000, "lane_switch", "primary changed to 1", instance=1),
                Event(60_000_000, "reset", "yaw reset", instance=0)],
        estimator="EKF2")


def synthetic_evaluation(log: FlightLog | None = None):
    """The engine's own evaluation of the synthetic flight (its windows are what the timeline must
    draw), with verdicts, diagnoses and findings set as a faulty flight would give them: the
    blueprint and finding tests need a known set, whatever the engine makes of random data."""
    ev = evaluate(log or synthetic_log())
    verdicts = {("gnss_vel", 0): ("consistent", []), ("gnss_vel", 1): ("overconfident", ["overconfident"]),
                ("baro_hgt", 0): ("consistent", []), ("mag", 1): ("consistent", ["biased"])}
    for rec in ev.result.sensors:
        rec.verdict, rec.diagnoses = verdicts[(rec.sensor, rec.instance)]
    ev.result.status = "fail"
    ev.result.findings = [
        Finding(code="NIS001", severity="fail", sensor="gnss_vel", instance=1, t_start=100.5, t_end=120.0,
                message="NIS above band"),
        Finding(code="GATE002", severity="warn", sensor="mag", instance=1, t_start=50.0, t_end=None,
                message="rejections cluster"),
        Finding(code="LOG003", severity="info", sensor=None, instance=None, t_start=None, t_end=None,
                message="in-air from land detector"),
    ]
    return ev


# ----------------------------------------------------------------------------------------------
# read-back helpers (rerun's own reader, pure pyarrow)
# ----------------------------------------------------------------------------------------------

class Rrd:
    def __init__(self, path):
        self.path = str(path)
        self.reader = RrdReader(self.path)
        self.chunks = list(self.reader.stream())

    def entities(self) -> set[str]:
        return {str(c.entity_path) for c in self.chunks}

    def column(self, entity, component, static=False):
        """(times in µs, values) of ``component`` on ``entity``, sorted by time."""
        times, vals = [], []
        for c in self.chunks:
            if str(c.entity_path) != entity or bool(c.is_static) != static:
                continue
            rb = c.to_record_batch()
            if component not in rb.schema.names:
                continue
            if not static:
                times.append(rb.column(P.TIMELINE))
            vals.append(rb.column(component))
        if not vals:
            return np.zeros(0, np.int64), []
        v = pa.concat_arrays(vals).to_pylist()
        if static:
            return np.zeros(0, np.int64), v
        t = pa.concat_arrays(times).to_numpy().astype("timedelta64[ns]").astype(np.int64)
        order = np.argsort(t, kind="stable")
        return t[order] // 1000, [v[i] for i in order]

    def scalars(self, entity):
        t, v = self.column(entity, "Scalars:scalars")
        return t, np.array([x if len(x) > 1 else x[0] for x in v], dtype=float)

    def strings(self, entity, component, static=False):
        """Like :meth:`column` for one-string-per-row components (rows come back as lists)."""
        t, v = self.column(entity, component, static)
        return t, [x[0] if isinstance(x, list) and len(x) == 1 else x for x in v]

    def texts(self, prefix):
        rows = []
        for e in sorted(self.entities()):
            if e == prefix or e.startswith(prefix + "/"):
                t, text = self.strings(e, "TextLog:text")
                _, level = self.strings(e, "TextLog:level")
                rows += [(e, int(a), b, c) for a, b, c in zip(t, text, level)]
        return rows


@pytest.fixture(scope="module")
def synthetic_rrd(tmp_path_factory):
    log = synthetic_log()
    ev = synthetic_evaluation(log)
    path = tmp_path_factory.mktemp("rrd") / "synthetic.rrd"
    write_rrd(log, ev, path)
    return log, ev, Rrd(path)


# ----------------------------------------------------------------------------------------------
# synthetic tests
# ----------------------------------------------------------------------------------------------

def test_entity_tree(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    ents = rrd.entities()
    for s in log.streams:
        base = f"/ekf{s.instance}/{s.sensor}"
        for axis in s.axes:
            assert f"{base}/innovation/{axis}" in ents
            assert f"{base}/sigma/{axis}" in ents
        for what in ("sample", "window_mean", "band"):
            assert f"{base}/nis/{what}" in ents
        assert f"{base}/test_ratio/gate" in ents
        assert f"{base}/rejected" in ents or not s.rejected.any()
    assert "/ekf0/gnss_vel/innovation/N" in ents
    assert "/ekf1/mag/test_ratio/max" in ents and "/ekf1/mag/test_ratio/x" not in ents
    assert {"/motion/speed", "/motion/turn_rate", "/phases/in_air", "/phases/primary",
            "/phases/events", "/report/summary"} <= ents


def test_innovation_values_and_times_equal_model(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    for s in log.streams:
        for j, axis in enumerate(s.axes):
            t, v = rrd.scalars(P.innovation_path(s.instance, s.sensor, axis))
            np.testing.assert_array_equal(t, s.time_us)
            np.testing.assert_array_equal(v, s.innovation[:, j])


def test_sigma_bands(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    s = log.stream("baro_hgt", 0)
    t, v = rrd.scalars(P.sigma_path(0, "baro_hgt", "D"))
    ok = np.isfinite(s.innovation_variance[:, 0])
    np.testing.assert_array_equal(t, s.time_us[ok])
    sd = np.sqrt(s.innovation_variance[ok, 0])
    np.testing.assert_allclose(v, np.column_stack([sd, -sd, 5 * sd, -5 * sd]))


def test_nis_and_band(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    s = log.stream("gnss_vel", 1)
    t, v = rrd.scalars(P.nis_path(1, "gnss_vel", "sample"))
    np.testing.assert_array_equal(t, s.time_us)
    np.testing.assert_allclose(v, nis(s.innovation, s.innovation_variance))
    # the audit's windows: in-air rows only (20-280 s), 50..99 samples each (2600 in-air rows at 10 Hz),
    # each drawn at its first and last sample with its own chi-square band (k = 3), E[NIS] = k
    air = (s.time_us >= 20_000_000) & (s.time_us <= 280_000_000)
    t_air, nis_air = s.time_us[air], nis(s.innovation, s.innovation_variance)[air]
    tb, band = rrd.scalars(P.nis_path(1, "gnss_vel", "band"))
    tm, means = rrd.scalars(P.nis_path(1, "gnss_vel", "window_mean"))
    np.testing.assert_array_equal(tm, tb)
    first, last = tm[0::2], tm[1::2]
    start, stop = np.searchsorted(t_air, first), np.searchsorted(t_air, last) + 1
    np.testing.assert_array_equal(t_air[start], first)
    np.testing.assert_array_equal(start[1:], stop[:-1])        # the windows tile the in-air rows
    assert start[0] == 0 and stop[-1] == len(t_air)
    sizes = stop - start
    assert sizes.min() >= 50 and sizes.max() <= 99 and len(sizes) == len(t_air) // 50
    np.testing.assert_allclose(means[0::2], [nis_air[a:b].mean() for a, b in zip(start, stop)], rtol=1e-12)
    lo, hi = window_bands(sizes.astype(float), 3, 0.05)
    np.testing.assert_allclose(band[0::2, 0], lo, rtol=1e-12)
    np.testing.assert_allclose(band[0::2, 1], hi, rtol=1e-12)
    assert np.all(band[:, 2] == 3.0)
    assert means.max() > hi.max()  # the burst is visible as a window mean
    # the NaN-variance row of baro was dropped, not logged as NaN
    t_b, v_b = rrd.scalars(P.nis_path(0, "baro_hgt", "sample"))
    assert len(t_b) == log.stream("baro_hgt", 0).n - 1 and np.isfinite(v_b).all()


def test_test_ratio_and_gate(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    s = log.stream("gnss_vel", 0)
    for j, axis in enumerate(s.axes):
        t, v = rrd.scalars(P.test_ratio_path(0, "gnss_vel", axis))
        np.testing.assert_array_equal(t, s.time_us)
        np.testing.assert_allclose(v, s.test_ratio[:, j])
    t, gate = rrd.scalars(P.test_ratio_path(0, "gnss_vel", "gate"))
    assert list(gate) == [1.0, 1.0] and t[0] == s.time_us[0] and t[-1] == s.time_us[-1]
    # aggregation keeps spikes: MinMax on the test ratio series
    _, pol = rrd.column(P.test_ratio_path(0, "gnss_vel", "N"), "SeriesLines:aggregation_policy", static=True)
    assert pol and pol[0] is not None


def test_rejected_markers_exactly_at_rejected_samples(synthetic_rrd):
    log, _, rrd = synthetic_rrd
    for s in log.streams:
        path = P.rejected_path(s.instance, s.sensor)
        t, v = rrd.scalars(path)
        np.testing.assert_array_equal(t, s.time_us[s.rejected])
        expected = np.nanmax(s.test_ratio[s.rejected], axis=1) if s.rejected.any() else []
        np.testing.assert_allclose(v, expected)
        if s.rejected.any():
            assert (v > 1).all()
            _, labels = rrd.strings(path, "TextLog:text")
            assert len(labels) == s.rejected.sum()
            assert f"test ratio {v[0]:.3g}" in labels[0]
            _, marker = rrd.column(path, "SeriesPoints:markers", static=True)
            assert marker  # crosses are a static style


def test_findings_are_text_log_rows(synthetic_rrd):
    log, ev, rrd = synthetic_rrd
    rows = rrd.texts("/findings")
    assert len(rows) == len(ev.result.findings)
    by_code = {text.split("]")[0][1:]: (e, t, level) for e, t, text, level in rows}
    e, t, level = by_code["NIS001"]
    assert e == "/findings/ekf1/gnss_vel" and t == 100_500_000 and level == "ERROR"
    e, t, level = by_code["GATE002"]
    assert e == "/findings/ekf1/mag" and t == 50_000_000 and level == "WARN"
    e, t, level = by_code["LOG003"]
    assert e == "/findings/log" and t == log.start_us and level == "INFO"
    events = rrd.texts("/phases/events")
    assert [r[1] for r in events] == [60_000_000, 150_000_000]


def test_phases_state_lanes(synthetic_rrd):
    _, _, rrd = synthetic_rrd
    t, states = rrd.strings("/phases/in_air", "StateChange:state")
    assert list(t) == [1_000_000, 20_000_000, 280_000_000]
    assert states == ["on ground", "in air", "on ground"]
    t, states = rrd.strings("/phases/primary", "StateChange:state")
    assert list(t) == [1_000_000, 150_000_000] and states == ["ekf0", "ekf1"]


def test_blueprint_in_file_flagged_first(synthetic_rrd):
    _, _, rrd = synthetic_rrd
    assert rrd.reader.blueprints(), "no blueprint store in the .rrd"
    assert rrd.reader.recordings()[0].application_id == "ekf-audit"
    from auditor.timeline.recording import record
    _, lay = record(synthetic_log(), synthetic_evaluation())
    order = [(s.instance, s.sensor) for s in lay.streams]
    # flagged (overconfident ekf1 gnss_vel, diagnosed ekf1 mag) first, worst finding first
    assert order[:2] == [(1, "gnss_vel"), (1, "mag")]
    assert set(order[2:]) == {(0, "gnss_vel"), (0, "baro_hgt")}


def test_blueprint_view_names():
    from auditor.timeline.layout import tab_name
    from auditor.timeline.recording import record
    _, lay = record(synthetic_log(), synthetic_evaluation())
    assert tab_name(lay.streams[0]) == "⚠ ekf1 gnss_vel (overconfident)"
    assert tab_name(lay.streams[1]) == "⚠ ekf1 mag (biased)"
    assert not lay.streams[-1].flagged


def test_no_report_means_no_findings_no_flags(tmp_path):
    path = write_rrd(synthetic_log(), None, tmp_path / "noreport.rrd")
    rrd = Rrd(path)
    assert not rrd.texts("/findings")
    assert "/ekf0/gnss_vel/innovation/N" in rrd.entities()
    # not audited: no window means, the nominal band for 50 samples over the whole stream
    s = synthetic_log().stream("gnss_vel", 1)
    assert P.nis_path(1, "gnss_vel", "window_mean") not in rrd.entities()
    t, band = rrd.scalars(P.nis_path(1, "gnss_vel", "band"))
    b = chi2_band(50, 3)
    assert list(t) == [s.time_us[0], s.time_us[-1]]
    np.testing.assert_allclose(band, [[b.low, b.high, 3.0]] * 2)


def test_build_recording_memory_sink(tmp_path):
    log = synthetic_log()
    rec = build_recording(log, synthetic_evaluation(log))
    mem = rec.memory_recording()
    rec.flush()
    path = tmp_path / "memory.rrd"
    path.write_bytes(mem.drain_as_bytes())
    rrd = Rrd(path)                    # the same recording as write_rrd's, read back with rerun's reader
    assert {f"/ekf{s.instance}/{s.sensor}/innovation/{a}" for s in log.streams for a in s.axes} <= rrd.entities()
    s = log.stream("gnss_vel", 0)
    t, v = rrd.scalars(P.innovation_path(0, "gnss_vel", "E"))
    np.testing.assert_array_equal(t, s.time_us)
    np.testing.assert_array_equal(v, s.innovation[:, 1])
    t, v = rrd.scalars(P.rejected_path(0, "gnss_vel"))
    assert len(t) == len(range(0, 3000, 97))                    # every 97th sample was rejected
    np.testing.assert_allclose(v, 9.0)                          # at 3 gates: test ratio 3**2
    assert sorted(r[2].split("]")[0][1:] for r in rrd.texts("/findings")) == ["GATE002", "LOG003", "NIS001"]


def test_rerun_off_does_not_make_an_empty_file(tmp_path, monkeypatch):
    from auditor.timeline import TimelineError
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(TimelineError, match="RERUN=off"):
        build_recording(synthetic_log(), None)
    path = write_rrd(synthetic_log(), None, tmp_path / "forced.rrd")  # explicit file: lifted
    assert "/ekf0/gnss_vel/innovation/N" in Rrd(path).entities()
    assert os.environ["RERUN"] == "off"  # restored


def test_native_view_without_display_falls_back_to_file(tmp_path, monkeypatch):
    from auditor.timeline.viewer import open_native
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    log = synthetic_log(str(tmp_path / "flight.ulg"))
    result = open_native(log, synthetic_evaluation(log))
    assert result.mode == "file" and result.rrd == tmp_path / "flight.rrd"
    assert "no display" in result.message and str(result.rrd) in result.message
    assert "/ekf0/gnss_vel/innovation/N" in Rrd(result.rrd).entities()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11 failure mode is Linux-only")
def test_native_view_with_broken_display_falls_back(tmp_path, monkeypatch):
    from auditor.timeline import viewer
    if viewer.find_viewer() is None:
        pytest.skip("rerun viewer binary not installed")
    monkeypatch.setenv("DISPLAY", ":97")  # no X server there: the viewer dies at start-up
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    log = synthetic_log(str(tmp_path / "flight.ulg"))
    result = viewer.open_native(log, None, rrd=tmp_path / "given.rrd")
    assert result.mode == "file" and result.rrd == tmp_path / "given.rrd"
    assert Rrd(result.rrd).entities()


def test_native_viewer_receives_the_recording(tmp_path, monkeypatch):
    """With an X server (Xvfb) the native viewer starts and holds the recording and blueprint."""
    import shutil
    import time
    from auditor.timeline import viewer
    xvfb = shutil.which("Xvfb")
    if xvfb is None or viewer.find_viewer() is None or not sys.platform.startswith("linux"):
        pytest.skip("needs Xvfb and the rerun viewer binary to run the native viewer without a screen")
    display = f":{40 + os.getpid() % 50}"
    x = subprocess.Popen([xvfb, display, "-screen", "0", "1280x800x24"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        if x.poll() is not None:
            pytest.skip("Xvfb did not start")
        monkeypatch.setenv("DISPLAY", display)
        result = viewer.open_native(synthetic_log(str(tmp_path / "flight.ulg")), synthetic_evaluation())
        if result.mode == "file":
            pytest.skip(f"no usable graphics under Xvfb: {result.message}")
        assert result.mode == "native" and result.pid and result.url.startswith("rerun+http://127.0.0.1:")
        try:
            from rerun.experimental import ViewerClient
            state = None
            for _ in range(50):
                state = ViewerClient(result.url).get_state()
                if state.recordings and state.views:
                    break
                time.sleep(0.2)
            assert any("ekf-audit" in r.store_id for r in state.recordings)
            assert any(v.name.startswith("NIS") for v in state.views)
        finally:
            os.kill(result.pid, 15)
    finally:
        x.terminate()
        x.wait(timeout=10)


def test_web_viewer_serves_on_localhost(tmp_path):
    from auditor.timeline import viewer
    if viewer.find_viewer() is None:
        pytest.skip("rerun viewer binary not installed")
    seen = {}

    def ready(url):
        seen["url"] = url
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url.split("?")[0], timeout=10) as resp:
            seen["html"] = resp.read(4000).decode("utf-8", "replace")

    result = viewer.serve_web(synthetic_log(), synthetic_evaluation(), serve_seconds=0.5, on_ready=ready)
    assert result.mode == "web" and "rerun" in seen["html"].lower()
    assert "127.0.0.1" in seen["url"]


def test_web_server_stops_its_process(tmp_path):
    from auditor.timeline import viewer
    exe = viewer.find_viewer()
    if exe is None:
        pytest.skip("rerun viewer binary not installed")
    with open(exe, "rb") as fh:  # the binary itself, not the venv's Python wrapper script
        assert fh.read(2) != b"#!"
    rrd = write_rrd(synthetic_log(), None, tmp_path / "s.rrd")
    server = viewer.WebServer(rrd).start()
    try:
        assert server.alive()
    finally:
        server.stop()
    assert server.proc.poll() is not None
    with pytest.raises(OSError):  # nothing left listening on either port
        import socket
        socket.create_connection(("127.0.0.1", server.web_port), timeout=0.5).close()


# ----------------------------------------------------------------------------------------------
# the CLI
# ----------------------------------------------------------------------------------------------

def _cli(*args, env=None, timeout=120):
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "auditor", *args], cwd=REPO, env=full_env,
                          capture_output=True, text=True, timeout=timeout)


def _open_real(name):
    from parsers import open_log
    return open_log(real_log_path(name))


def test_cli_errors_are_one_line(tmp_path):
    bad = tmp_path / "notalog.ulg"
    bad.write_bytes(b"hello world, not a log")
    r = _cli("view", str(bad), "--rrd", str(tmp_path / "x.rrd"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and str(bad) in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _cli("view", str(tmp_path / "missing.ulg"))
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


def test_cli_view_help_lists_modes():
    r = _cli("view", "--help")
    assert r.returncode == 0 and "--rrd" in r.stdout and "--web" in r.stdout
    assert "--serve-seconds" not in r.stdout


# ----------------------------------------------------------------------------------------------
# real logs
# ----------------------------------------------------------------------------------------------

REAL = [
    "flight-review-rs__ekf_failure.ulg",
    "pyulog__sample.ulg",
    "masterthesis-target-system__baseline_20260406_010254__00000001.BIN",
    "ardupilot-log-diagnosis__log_0036_mechanical_failure.bin",
]


@pytest.mark.parametrize("name", REAL)
def test_real_log_roundtrip(name, tmp_path):
    log = _open_real(name)
    assert log.streams, f"{name}: the parser found no innovation streams"
    ev = evaluate(log)
    rrd = Rrd(write_rrd(log, ev, tmp_path / "real.rrd"))
    assert rrd.reader.blueprints()
    ents = rrd.entities()
    for s in log.streams:
        for j, axis in enumerate(s.axes):
            path = P.innovation_path(s.instance, s.sensor, axis)
            ok = np.isfinite(s.innovation[:, j])
            if not ok.any():
                continue
            assert path in ents
            t, v = rrd.scalars(path)
            np.testing.assert_array_equal(t, s.time_us[ok])
            np.testing.assert_array_equal(v, s.innovation[ok, j])
        if s.rejected.any():
            t, _ = rrd.scalars(P.rejected_path(s.instance, s.sensor))
            np.testing.assert_array_equal(t, s.time_us[s.rejected])
    assert len(rrd.texts("/findings")) == len(ev.result.findings)


@pytest.mark.parametrize("name", ["flight-review-rs__ekf_failure.ulg",
                                  "ardupilot-log-diagnosis__log_0036_mechanical_failure.bin"])
def test_window_means_are_the_reports_windows(name, tmp_path):
    """The plotted NIS window means reproduce the report's window counts above/below its band."""
    log = _open_real(name)
    ev = evaluate(log)
    report = ev.result.to_dict()
    rrd = Rrd(write_rrd(log, ev, tmp_path / "w.rrd"))
    checked = 0
    for e in report["sensors"]:
        if not e.get("window"):
            continue
        tm, means = rrd.scalars(P.nis_path(e["instance"], e["sensor"], "window_mean"))
        tb, band = rrd.scalars(P.nis_path(e["instance"], e["sensor"], "band"))
        np.testing.assert_array_equal(tm, tb)
        # two rows per window: at its first and at its last sample
        assert len(means) == 2 * e["windows"]
        np.testing.assert_array_equal(means[0::2], means[1::2])
        means, low, high = means[0::2], band[0::2, 0], band[0::2, 1]
        assert len(means) == e["windows"]
        assert int((means > high).sum()) == e["windows_high"] and int((means < low).sum()) == e["windows_low"]
        assert np.all(band[:, 2] == e["dof"])  # the expected value line: E[NIS] = degrees of freedom
        checked += 1
    assert checked, "no evaluated stream in the report"


def test_findings_carry_the_fix(tmp_path):
    log = synthetic_log()
    ev = synthetic_evaluation(log)
    ev.result.findings[0].fix = Fix(param="EKF2_GPS_V_NOISE", current=0.5, suggested=0.9, why="x")
    rrd = Rrd(write_rrd(log, ev, tmp_path / "fix.rrd"))
    texts = [r[2] for r in rrd.texts("/findings")]
    assert any("fix: EKF2_GPS_V_NOISE 0.5 → 0.9" in x for x in texts)


def test_cli_view_rrd_real_log(tmp_path):
    log_path = real_log_path("flight-review-rs__ekf_failure.ulg")
    out = tmp_path / "out.rrd"
    r = _cli("view", str(log_path), "--rrd", str(out), env={"RERUN": "off"})
    assert r.returncode == 0, r.stderr
    assert "RERUN=off ignored" in r.stderr
    assert out.stat().st_size > 0 and Rrd(out).reader.blueprints()


def test_cli_view_without_display_writes_file(tmp_path):
    from auditor.timeline import viewer
    log_path = real_log_path("flight-review-rs__ekf_failure.ulg")
    out = tmp_path / "fallback.rrd"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "auditor", "view", str(log_path), "--rrd", str(out), "--viewer"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "cannot start the rerun viewer" in r.stderr and str(out) in r.stderr
    assert out.stat().st_size > 0 and Rrd(out).reader.blueprints()
    assert viewer.display_problem() is None or "no display" in viewer.display_problem()


def test_cli_rerun_off_refuses_viewer(tmp_path):
    log_path = real_log_path("flight-review-rs__ekf_failure.ulg")
    r = _cli("view", str(log_path), env={"RERUN": "off"})
    assert r.returncode == 2 and "RERUN=off" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_web_prints_localhost_url():
    from auditor.timeline import viewer
    if viewer.find_viewer() is None:
        pytest.skip("rerun viewer binary not installed")
    log_path = real_log_path("flight-review-rs__ekf_failure.ulg")
    r = _cli("view", str(log_path), "--web", "--serve-seconds", "1")
    assert r.returncode == 0, r.stderr
    url = r.stdout.strip().splitlines()[0]
    assert url.startswith("http://127.0.0.1:") and "url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url
