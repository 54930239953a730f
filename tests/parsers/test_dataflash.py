"""ArduPilot DataFlash parser: real logs, numpy-vs-pymavlink exactness, NIS rebuild, bad input."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from conftest import REAL_LOGS, missing, real_log_path
from parsers import LogError, open_log
from parsers.dataflash.ekf import implied_variance
from parsers.dataflash.records import DataFlash


EKF3_LOGS = {"GCS_USV__00000001.BIN": 2,
             "masterthesis-target-system__baseline_20260406_010254__00000001.BIN": 2}
EKF2_LOGS = {"ardupilot-log-diagnosis__log_0036_mechanical_failure.bin": 2,
             "autonomous-soaring__2023-11-23_22-29-21.bin": 2,
             "pymavlink__test.BIN": 2}
COMPARED_TYPES = ("XKF1", "XKF2", "XKF3", "XKF4", "XKF5", "XKFS", "XKV1", "XKV2", "XKQ", "XKY0",
                  "NKF1", "NKF2", "NKF3", "NKF4", "NKF5", "NKF6", "NKF8", "NKF9", "NKQ", "NKY0",
                  "SIM", "SIM2", "ORGN")


def dataflash_logs() -> list[Path]:
    if not REAL_LOGS.is_dir():
        return []
    return sorted(p for p in REAL_LOGS.iterdir()
                  if p.is_file() and p.open("rb").read(2) == b"\xa3\x95")


def all_logs():
    logs = dataflash_logs()
    if not logs:
        return [pytest.param(None, marks=pytest.mark.skip(
            reason=f"no DataFlash logs in {REAL_LOGS} (set EKF_AUDITOR_REAL_LOGS)"))]
    return [pytest.param(p, id=p.name[:28]) for p in logs]


_LOG_CACHE: dict[str, object] = {}


def load(path: Path):
    key = str(path)
    if key not in _LOG_CACHE:
        _LOG_CACHE[key] = open_log(path)
    return _LOG_CACHE[key]


def pymavlink_reader(path: Path):
    from pymavlink import DFReader
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return DFReader.DFReader_binary(str(path), zero_time_base=True)


def pymavlink_messages(reader, mtype: str) -> list:
    reader.rewind()
    out = []
    while True:
        m = reader.recv_match(type=mtype, strict=True)
        if m is None:
            return out
        out.append(m)


# -- every log opens, per-core streams ---------------------------------------------------------

@pytest.mark.parametrize("path", all_logs())
def test_every_dataflash_log_opens(path):
    log = load(path)
    assert log.format == "dataflash" and log.autopilot == "ArduPilot"
    assert log.estimator in ("EKF2", "EKF3")
    assert log.streams, log.warnings
    assert log.end_us > log.start_us
    assert log.sha256 and len(log.sha256) == 64
    assert log.parameters and all(isinstance(v, float) for v in log.parameters.values())
    assert log.in_air_source
    for s in log.streams:
        assert s.time_us.dtype == np.int64 and np.all(np.diff(s.time_us) >= 0)
        assert s.innovation.shape == s.innovation_variance.shape == s.test_ratio.shape
        assert s.innovation.shape == (s.n, len(s.axes))
        assert s.fused.shape == s.rejected.shape == (s.n,)
        assert s.gate is not None and s.gate >= 1.0 and s.gate_param
        assert s.nis_kind in ("exact", "pooled", "worst_axis")
        assert s.sensor in ("gnss_pos", "gnss_vel", "baro_hgt", "gnss_hgt", "rng_hgt", "mag",
                            "heading", "airspeed", "optical_flow", "ev_hgt")
        if s.sensor in ("gnss_pos", "gnss_vel", "mag"):
            assert np.array_equal(s.rejected, s.test_ratio[:, 0] > 1)
        assert np.all(s.rejected <= (s.test_ratio[:, 0] > 1)) or s.sensor == "airspeed"
        assert np.array_equal(s.fused, ~s.rejected)


@pytest.mark.parametrize("name,cores,estimator",
                         [(k, v, "EKF3") for k, v in EKF3_LOGS.items()] +
                         [(k, v, "EKF2") for k, v in EKF2_LOGS.items()])
def test_streams_per_core(name, cores, estimator):
    log = load(real_log_path(name))
    assert log.estimator == estimator
    assert log.instances == list(range(cores))
    for core in range(cores):
        sensors = {s.sensor for s in log.streams if s.instance == core}
        assert {"gnss_vel", "gnss_pos", "baro_hgt"} <= sensors, sensors
        assert "heading" in sensors or "mag" in sensors
    kinds = {s.sensor: (s.nis_kind, s.test_ratio_kind) for s in log.streams}
    assert kinds["gnss_pos"] == ("pooled", "pooled")
    assert kinds["gnss_vel"] == ("pooled", "pooled")
    assert kinds["baro_hgt"] == ("exact", "per_axis")
    if "mag" in kinds:
        assert kinds["mag"] == ("worst_axis", "max_over_axes")
    assert log.primary and log.primary[0][1] in range(cores)
    assert set(log.states) == set(range(cores))


def test_parameter_names_and_gates():
    log = load(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    s = {x.sensor: x for x in log.streams if x.instance == 0}
    assert (s["gnss_vel"].gate_param, s["gnss_vel"].gate) == ("EK3_VEL_I_GATE", 5.0)
    assert s["gnss_pos"].noise_param == "EK3_POSNE_M_NSE"
    assert s["gnss_pos"].delay_param == "GPS_DELAY_MS"
    assert (s["baro_hgt"].delay_param, s["baro_hgt"].noise_param) == ("EK3_HGT_DELAY",
                                                                       "EK3_ALT_M_NSE")
    assert (s["mag"].gate_param, s["mag"].gate) == ("EK3_MAG_I_GATE", 3.0)
    old = load(real_log_path("ardupilot-log-diagnosis__log_0036_mechanical_failure.bin"))
    s2 = {x.sensor: x for x in old.streams if x.instance == 0}
    assert s2["gnss_vel"].gate_param == "EK2_VEL_I_GATE"
    assert s2["gnss_vel"].delay_param == "EK2_GPS_DELAY"   # Copter 3.4 still had it


@pytest.mark.parametrize("path", all_logs())
def test_parameters_equal_pymavlink(path):
    r = pymavlink_reader(path)
    pymavlink_messages(r, "PARM")  # fills r.params
    assert load(path).parameters == {k: float(v) for k, v in r.params.items()}


# -- numpy decoding is exactly pymavlink's ------------------------------------------------------

@pytest.mark.parametrize("path", all_logs())
def test_numpy_decode_equals_pymavlink(path):
    """Every field of the EKF/SIM types, bit for bit, after the same FMTU scaling."""
    df = DataFlash(str(path))
    r = pymavlink_reader(path)
    compared = 0
    for mtype in COMPARED_TYPES:
        table = df.decode(mtype)
        if table is None:
            continue
        msgs = pymavlink_messages(r, mtype)
        assert len(msgs) == len(table), mtype
        for col in table.fmt.columns:
            ours = table[col]
            theirs = np.array([getattr(m, col) for m in msgs])
            if ours.dtype.kind == "S":
                assert [x.split(b"\0")[0].decode() for x in ours] == list(theirs), (mtype, col)
                continue
            if col in table.fmtu_scaled:
                # pymavlink leaves FMTU multipliers unapplied; apply the same one to compare
                theirs = theirs.astype(np.float64) / (1.0 / table.fmtu_scaled[col])
            assert np.array_equal(ours.astype(np.float64), theirs.astype(np.float64),
                                  equal_nan=True), (mtype, col)
            compared += 1
    df.close()
    assert compared > 20


def test_pymavlink_ignores_fmtu_multipliers_on_a_real_log():
    """XKF3.IMX..IMZ are int16 'h' with FMTU multiplier C (1e-3): mGauss on disk, Gauss by the
    log's own metadata.  pymavlink returns the raw mGauss integers."""
    path = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    df = DataFlash(str(path))
    x3 = df.decode("XKF3")
    assert df.formats["XKF3"].mults[8:11] == "CCC" and x3.fmtu_scaled["IMX"] == 0.001
    theirs = np.array([m.IMX for m in pymavlink_messages(pymavlink_reader(path), "XKF3")])
    assert theirs.dtype.kind == "i" and np.abs(theirs).max() >= 1
    assert np.array_equal(x3["IMX"], theirs / 1000.0)
    mag = load(path).stream("mag", 0)
    assert mag.units == "Gauss" and np.nanmax(np.abs(mag.innovation)) < 0.5


def _rewrite(data: bytearray, df: DataFlash, name: str, new_format: str, new_mults: str):
    """Change one type's FMT format letters and FMTU multipliers in place (same sizes)."""
    f = df.formats[name]
    # FMT records: header(3) Type(1) Length(1) Name(4) Format(16) Columns(64)
    pos = 0
    while True:
        pos = data.find(b"\xa3\x95\x80" + bytes([f.type_id]), pos)
        if pos < 0:
            break
        if data[pos + 5:pos + 9].rstrip(b"\0") == name.encode():
            data[pos + 9:pos + 25] = new_format.encode().ljust(16, b"\0")
        pos += 1
    fmtu = df.formats["FMTU"]
    for ofs in df.offsets("FMTU"):
        # FMTU: header(3) TimeUS(8) FmtType(1) UnitIds(16) MultIds(16)
        if data[ofs + 11] == f.type_id:
            data[ofs + 28:ofs + 44] = new_mults.encode().ljust(16, b"\0")
    assert fmtu.length == 44


def test_fmtu_multiplier_where_pymavlink_is_wrong(tmp_path):
    """Newer firmware logs XKF4 SV..SVT as uint16 with FMTU multiplier B (1e-2).

    pymavlink returns the raw integer; the numpy decoder applies the multiplier.  Built by
    relabelling an old-format ('c', int16 x 100) XKF4 as 'H' + mult 'B': same bytes, so the
    correct values are known (the old log's own).
    """
    src = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    df = DataFlash(str(src))
    old = df.decode("XKF4")
    data = bytearray(src.read_bytes())
    _rewrite(data, df, "XKF4", "QBHHHHHfffHBIHb", "F-BBBBB-??-----")
    df.close()
    new_path = tmp_path / "xkf4_uint16.bin"
    new_path.write_bytes(bytes(data))

    new_df = DataFlash(str(new_path))
    new = new_df.decode("XKF4")
    assert new_df.formats["XKF4"].letters == "QBHHHHHfffHBIHb"
    assert set(new.fmtu_scaled) == {"SV", "SP", "SH", "SM", "SVT"}
    msgs = pymavlink_messages(pymavlink_reader(new_path), "XKF4")
    sm_pymavlink = np.array([m.SM for m in msgs], dtype=np.float64)
    assert np.array_equal(new["SM"], old["SM"])                 # ours: 0.03 stays 0.03
    assert np.array_equal(sm_pymavlink, np.round(old["SM"] * 100))  # pymavlink: 3, not 0.03
    assert sm_pymavlink.max() >= 1 and new["SM"].max() < sm_pymavlink.max()
    log = open_log(new_path)
    ref = load(src)
    a = {s.key: s for s in log.streams}
    for s in ref.streams:
        assert np.array_equal(a[s.key].test_ratio, s.test_ratio, equal_nan=True)
    new_df.close()


# -- NIS rebuilt from the logged ratios -----------------------------------------------------------

@pytest.mark.parametrize("name", list(EKF3_LOGS) + list(EKF2_LOGS))
def test_exact_nis_equals_gate_times_logged_ratio_squared(name):
    path = real_log_path(name)
    log = load(path)
    r = pymavlink_reader(path)
    fam = "XKF4" if log.estimator == "EKF3" else "NKF4"
    msgs = pymavlink_messages(r, fam)
    legacy = not hasattr(msgs[0], "C")
    by_key = {}
    for m in msgs:
        by_key[(0 if legacy else m.C, m.TimeUS)] = m
    if legacy:
        for m in pymavlink_messages(r, "NKF9"):
            by_key[(1, m.TimeUS)] = m
    field = {"baro_hgt": "SH", "gnss_hgt": "SH", "heading": "SM", "airspeed": "SVT"}
    checked = 0
    for s in log.streams:
        if s.nis_kind != "exact":
            continue
        logged = np.array([getattr(by_key[(s.instance, int(t))], field[s.sensor])
                           for t in s.time_us])
        nis = s.gate ** 2 * s.test_ratio[:, 0]
        assert np.allclose(nis, (s.gate * logged) ** 2, rtol=1e-12, atol=0)
        ok = np.isfinite(s.innovation_variance[:, 0])
        # the rebuilt variance reproduces the same NIS from the innovation
        assert np.allclose(s.innovation[ok, 0] ** 2 / s.innovation_variance[ok, 0], nis[ok],
                           rtol=1e-9)
        assert np.all(np.isnan(s.innovation_variance[logged == 0, 0]))
        checked += int(ok.sum())
    assert checked > 10


def test_optical_flow_from_xkf5(tmp_path):
    """No shared log fuses flow; write flow values into a copy's XKF5 records (NI, FIX, FIY)."""
    src = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    df = DataFlash(str(src))
    ofs = df.offsets("XKF5")
    assert df.formats["XKF5"].letters.startswith("QBBhh")
    df.close()
    data = np.frombuffer(bytearray(src.read_bytes()), dtype=np.uint8).copy()
    i = np.arange(len(ofs))
    ni = (10 + i % 40).astype(np.uint8)             # 100 x max flow test ratio (not a sqrt)
    fix = (100 + i % 50).astype("<i2")              # 1000 x rad/s
    fiy = (-30 - i % 7).astype("<i2")
    # record: header(3) TimeUS(8) C(1) NI(1) FIX(2) FIY(2)
    data[ofs + 12] = ni
    data[(ofs + 13)[:, None] + np.arange(2)] = fix.view(np.uint8).reshape(-1, 2)
    data[(ofs + 15)[:, None] + np.arange(2)] = fiy.view(np.uint8).reshape(-1, 2)
    p = tmp_path / "flow.bin"
    p.write_bytes(data.tobytes())
    log = open_log(p)
    flow = [s for s in log.streams if s.sensor == "optical_flow"]
    assert len(flow) == 1 and flow[0].instance == 0     # XKF5 is logged for the primary only
    s = flow[0]
    assert (s.nis_kind, s.test_ratio_kind, s.axes, s.units) == ("worst_axis", "max_over_axes",
                                                                ("X", "Y"), "rad/s")
    assert (s.gate, s.gate_param, s.noise_param, s.delay_param) == (
        3.0, "EK3_FLOW_I_GATE", "EK3_FLOW_M_NSE", "EK3_FLOW_DELAY")
    assert s.n == len(ofs)
    assert np.array_equal(s.test_ratio[:, 0], ni / 100.0)
    assert np.isnan(s.test_ratio[:, 1]).all()
    assert np.array_equal(s.innovation[:, 0], fix / 1000.0)
    worst = np.max(s.innovation ** 2, axis=1)
    assert np.allclose(s.innovation_variance[:, 0], worst / (9.0 * ni / 100.0))
    assert np.array_equal(s.rejected, ni > 100)


def test_airspeed_exact_nis(tmp_path):
    """No shared log fuses airspeed; write IVT (XKF3) and SVT (XKF4) into a copy."""
    src = real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN")
    df = DataFlash(str(src))
    f3, f4 = df.formats["XKF3"], df.formats["XKF4"]
    o3, o4 = df.offsets("XKF3"), df.offsets("XKF4")
    at3 = f3.dtype.fields["IVT"][1]
    at4 = f4.dtype.fields["SVT"][1]
    ts4 = f4.dtype.fields["TS"][1]
    df.close()
    data = np.frombuffer(bytearray(src.read_bytes()), dtype=np.uint8).copy()
    i = np.arange(len(o3))
    ivt = (50 + i % 97).astype("<i2")               # 100 x m/s
    svt = (20 + i % 113).astype("<i2")              # 100 x sqrt(tas test ratio)
    data[(o3 + at3)[:, None] + np.arange(2)] = ivt.view(np.uint8).reshape(-1, 2)
    data[(o4 + at4)[:, None] + np.arange(2)] = svt.view(np.uint8).reshape(-1, 2)
    data[o4 + ts4] &= 0xEF                          # clear the airspeed timeout bit (TS bit 4)
    p = tmp_path / "tas.bin"
    p.write_bytes(data.tobytes())
    log = open_log(p)
    s = log.stream("airspeed", 0)
    assert s is not None and (s.nis_kind, s.gate, s.gate_param) == ("exact", 4.0, "EK3_EAS_I_GATE")
    rows = np.flatnonzero(DataFlash(str(p)).decode("XKF3")["C"] == 0)
    assert s.n == len(rows)
    logged = svt[rows] / 100.0
    assert np.allclose(s.gate ** 2 * s.test_ratio[:, 0], (s.gate * logged) ** 2, rtol=1e-12)
    assert np.allclose(s.innovation[:, 0] ** 2 / s.innovation_variance[:, 0],
                       (s.gate * logged) ** 2, rtol=1e-9)
    assert np.array_equal(s.rejected, logged > 1)


def test_implied_variance_pooled_and_worst_axis():
    nu = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 1.0]])
    r = np.array([1.0, 0.5, 0.0])
    s = implied_variance(nu, r, 5.0, "pooled")
    assert s[0, 0] == s[0, 1] == pytest.approx(25.0 / (25.0 * 1.0 * 2))
    assert np.isnan(s[1]).all() and np.isnan(s[2]).all()   # sum(nu^2)=0, ratio=0
    # pooled NIS = sum(nu^2)/S = k g^2 r
    assert (nu[0] ** 2 / s[0]).sum() == pytest.approx(2 * 25.0 * 1.0)
    w = implied_variance(np.array([[0.1, -0.3, 0.2]]), np.array([0.25]), 3.0, "worst_axis")
    assert w[0, 1] == pytest.approx(0.09 / (9 * 0.25))      # exact on the worst axis


@pytest.mark.parametrize("path", all_logs())
def test_deduplicated_rows_are_new_fusions(path):
    log = load(path)
    df = DataFlash(str(path))
    fam = "XKF3" if log.estimator == "EKF3" else "NKF3"
    x3 = df.decode(fam)
    for s in log.streams:
        if s.sensor == "optical_flow":
            continue
        if "C" in x3:
            rows = int((x3["C"] == s.instance).sum())
        else:  # legacy EKF2: NKF3 = core 0, NKF8 = core 1
            rows = len(df.decode("NKF3" if s.instance == 0 else "NKF8"))
        p = s.provenance
        assert s.n + p.dropped_duplicates + p.dropped_invalid + p.dropped_resets == rows
        # a kept row repeats the previous kept row only if a different (dropped) row came
        # between, or (GNSS) a GPS fix arrived since the previous row
        same = np.all((s.innovation[1:] == s.innovation[:-1]) |
                      (np.isnan(s.innovation[1:]) & np.isnan(s.innovation[:-1])), axis=1) & \
            (s.test_ratio[1:, 0] == s.test_ratio[:-1, 0])
        if s.sensor.startswith("gnss") and df.decode("GPS") is not None:
            gps = df.decode("GPS")
            fixes = np.sort(gps["TimeUS"][gps["Status"] >= 3].astype(np.int64))
            t = s.time_us
            arrived = np.searchsorted(fixes, t[1:], "right") > np.searchsorted(fixes, t[:-1], "right")
            same &= ~arrived
        assert same.sum() <= p.dropped_invalid + p.dropped_resets, (s.sensor, s.instance)
    df.close()
    gnss = [s for s in log.streams if s.sensor == "gnss_pos"]
    assert sum(s.provenance.dropped_duplicates for s in gnss) > 0


def test_changed_rows_rule():
    from parsers.dataflash.ekf import changed_rows
    nu = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.5], [1.0, 2.5], [1.0, 2.5]])
    ratio = np.array([0.1, 0.1, 0.1, 0.1, 0.3])   # frozen innovation, new ratio: a new test
    assert changed_rows(nu, ratio).tolist() == [True, False, True, False, True]


# -- truth --------------------------------------------------------------------------------

@pytest.mark.parametrize("name,limit", [
    ("GCS_USV__00000001.BIN", 0.5),
    ("masterthesis-target-system__baseline_20260406_010254__00000001.BIN", 1.0),
    ("autonomous-soaring__2023-11-23_22-29-21.bin", 5.0)])
def test_sitl_truth_is_in_the_ekf_frame(name, limit):
    log = load(real_log_path(name))
    assert log.truth is not None and "ORGN" in log.truth.frame_note
    primary = log.states[log.primary[0][1]]
    tr = log.truth
    est = np.column_stack([np.interp(tr.time_us, primary.time_us, primary.position_ned[:, k])
                           for k in range(3)])
    err = np.linalg.norm(est - tr.position_ned, axis=1)
    assert np.median(err) < limit
    # on the ground before take-off every SITL log agrees to a few cm
    first = tr.time_us < tr.time_us[0] + 3_000_000
    assert np.median(err[first]) < 0.3
    assert np.nanmedian(np.linalg.norm(tr.velocity_ned, axis=1)) < 50


@pytest.mark.parametrize("name", ["GCS_USV__00000001.BIN",
                                  "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"])
def test_sim2_decoded_only_around_sim_gives_the_same_truth(name):
    """SIM2 (~400 Hz) is decoded only next to SIM records; every record is still counted and the
    truth velocity is the one the full decode gives."""
    from parsers.dataflash.build import NEAR, WANTED, _build

    path = str(real_log_path(name))
    full = DataFlash(path, WANTED)
    near = DataFlash(path, WANTED, near=NEAR)
    assert near.count("SIM2") == full.count("SIM2") and near.coverage() == full.coverage()
    n_sim, n_sim2, n_near = len(near.decode("SIM")), len(full.decode("SIM2")), len(near.decode("SIM2"))
    assert min(n_sim, n_sim2) <= n_near <= min(4 * n_sim, n_sim2)
    a, b = _build(near, path, "x").truth, _build(full, path, "x").truth
    np.testing.assert_array_equal(a.velocity_ned, b.velocity_ned)
    np.testing.assert_array_equal(a.position_ned, b.position_ned)


def test_non_sitl_logs_have_no_truth():
    assert load(real_log_path("ardupilot-log-diagnosis__log_0036_mechanical_failure.bin")).truth is None


def test_in_air_sources():
    copter = load(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    assert copter.in_air and "NOT_LANDED" in copter.in_air_source
    plane = load(real_log_path("autonomous-soaring__2023-11-23_22-29-21.bin"))
    assert plane.in_air and plane.in_air_source.startswith("STAT.isFlying")
    a, b = plane.in_air[0]
    assert 10 < (b - a) * 1e-6 < 67
    assert load(real_log_path("GCS_USV__00000001.BIN")).in_air == []   # stationary boat, never armed


def test_motion_and_states():
    log = load(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    assert log.motion.velocity_ned.shape == (len(log.motion.time_us), 3)
    assert log.motion.angular_rate.shape[1] == 3 and log.motion.yaw is not None
    st = log.states[0]
    assert np.isfinite(st.position_var).any(axis=0).all()   # XKV1 (primary core)
    assert np.all(st.position_var[np.isfinite(st.position_var)] >= 0)


@pytest.mark.parametrize("name", ["GCS_USV__00000001.BIN", "autonomous-soaring__2023-11-23_22-29-21.bin",
                                  "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"])
def test_attitude_quaternion_per_core(name):
    """XKQ/NKQ give each core's attitude: a unit quaternion whose yaw is XKF1's (0.01 deg logged)."""
    log = load(real_log_path(name))
    assert len(log.states) == 2
    for st in log.states.values():
        q = st.attitude
        assert q.shape == (len(st.time_us), 4) and np.isfinite(q).all()
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-3)
        yaw_q = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
        assert np.degrees(np.abs(np.angle(np.exp(1j * (yaw_q - st.yaw))))).max() < 0.05


def test_gsf_yaw_is_a_compass_free_heading_in_radians():
    """XKY0 YC/YCS (deg) -> gsf_yaw / gsf_yaw_var (rad, rad^2) per core; in the SITL flight it
    tracks the true heading to about its own sigma, rows before it converged are NaN."""
    log = load(real_log_path("masterthesis-target-system__baseline_20260406_010254__00000001.BIN"))
    tr = log.truth
    for st in log.states.values():
        ok = np.isfinite(st.gsf_yaw)
        assert 0.9 < ok.mean() < 1.0                      # NaN until the estimator has run
        assert np.all(np.abs(st.gsf_yaw[ok]) <= 2 * np.pi + 1e-9) and np.all(st.gsf_yaw_var[ok] > 0)
        air = ok & log.in_air_mask(st.time_us)
        true_yaw = np.interp(st.time_us[air], tr.time_us, np.unwrap(tr.yaw))
        err = np.degrees(np.abs(np.angle(np.exp(1j * (st.gsf_yaw[air] - true_yaw)))))
        sigma = np.degrees(np.sqrt(np.median(st.gsf_yaw_var[air])))
        assert 1.0 < sigma < 10.0 and np.median(err) < 4 * sigma
    assert load(real_log_path("GCS_USV__00000001.BIN")).states[0].gsf_yaw is None   # not logged


# -- bad input ----------------------------------------------------------------------------

SRC = "masterthesis-target-system__baseline_20260406_010254__00000001.BIN"


def test_truncated_log_is_parsed_up_to_the_cut(tmp_path):
    src = real_log_path(SRC)
    data = src.read_bytes()
    p = tmp_path / "cut.bin"
    p.write_bytes(data[: len(data) // 2 + 17])
    log = open_log(p)
    assert any("truncated" in w for w in log.warnings)
    assert log.instances == [0, 1]
    assert log.end_us < load(src).end_us


def test_garbage_between_messages_is_skipped(tmp_path, capfd):
    src = real_log_path(SRC)
    data = src.read_bytes()
    df = DataFlash(str(src))
    at = int(df.offsets("XKF4")[400])
    df.close()
    rng = np.random.default_rng(7)
    junk = rng.integers(0, 256, 300, dtype=np.uint8).tobytes().replace(b"\xa3", b"\0")
    # a false XKF4 header in the middle of the garbage must not become a record
    junk = junk[:100] + b"\xa3\x95\x2f" + junk[100:]
    p = tmp_path / "garbage.bin"
    p.write_bytes(data[:at] + junk + data[at:])
    capfd.readouterr()
    log = open_log(p)
    out, err = capfd.readouterr()
    assert out == "" and err == ""          # pymavlink's C-level prints are captured
    assert any("not part of any complete record" in w for w in log.warnings)
    assert log.instances == [0, 1]          # the false XKF4 header did not invent a core
    ref = load(src)
    assert sum(s.n for s in log.streams) >= sum(s.n for s in ref.streams) - 3


def test_log_without_ekf_messages(tmp_path):
    src = real_log_path(SRC)
    data = src.read_bytes()
    df = DataFlash(str(src))
    keep = [(int(o), 89) for o in df.offsets("FMT")] + \
        [(int(o), df.formats["PARM"].length) for o in df.offsets("PARM")]
    df.close()
    p = tmp_path / "no_ekf.bin"
    p.write_bytes(b"".join(data[o:o + n] for o, n in sorted(keep)))
    log = open_log(p)
    assert log.streams == []
    assert any("no EKF3" in w for w in log.warnings)
    assert log.parameters["EK3_ENABLE"] == 1.0


@pytest.mark.parametrize("content", [b"\xa3\x95", b"\xa3\x95" + b"\0" * 4000,
                                     b"\xa3\x95\x80" + b"\xff" * 50])
def test_unreadable_dataflash_is_one_line_error(tmp_path, content):
    p = tmp_path / "bad.bin"
    p.write_bytes(content)
    with pytest.raises(LogError) as e:
        open_log(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_ulog_renamed_bin_is_not_read_as_dataflash(tmp_path):
    ulogs = sorted(REAL_LOGS.glob("*.ulg")) if REAL_LOGS.is_dir() else []
    if not ulogs:
        missing(f"no ULog in {REAL_LOGS}")
    from parsers import detect_format
    p = tmp_path / "renamed.bin"
    p.write_bytes(ulogs[0].read_bytes()[:4096])
    assert detect_format(str(p)) == "ulog"


@pytest.mark.parametrize("path", all_logs())
def test_chunked_index_is_independent_of_chunk_size(path):
    """Records cut by a chunk boundary are re-read from the next chunk, never lost or doubled."""
    whole = DataFlash(str(path), chunk_bytes=1 << 30)
    small = DataFlash(str(path), chunk_bytes=65521)  # a prime: boundaries fall mid-record
    assert whole.counts == small.counts
    for name in ("XKF4", "NKF4", "XKF3", "NKF3", "PARM", "MSG", "IMU"):
        a, b = whole.decode(name), small.decode(name)
        if a is None:
            assert b is None
            continue
        assert np.array_equal(a.offsets, b.offsets)
        for col in a.columns:
            nan_ok = a[col].dtype.kind == "f"
            assert np.array_equal(a[col], b[col], equal_nan=nan_ok), (name, col)
    assert (whole.start_us, whole.end_us) == (small.start_us, small.end_us)


@pytest.mark.parametrize("path", all_logs())
def test_text_messages_equal_pymavlink(path):
    r = pymavlink_reader(path)
    theirs = [m.Message for m in pymavlink_messages(r, "MSG")]
    ours = [e.text for e in load(path).events if e.kind in ("message", "reset", "lane_switch")
            and not e.text.startswith(("EV ", "core ", "ERR ", "EKF primary core"))]
    assert ours == theirs


def test_sha256_computed_during_the_pass():
    from parsers import file_sha256
    p = real_log_path("pymavlink__test.BIN")
    assert DataFlash(str(p), chunk_bytes=5000).sha256 == file_sha256(str(p))
    assert load(p).sha256 == file_sha256(str(p))


def test_gps_fix_crediting_counts_each_fix_at_most_once():
    from parsers.dataflash.ekf import credit_fixes
    t = np.arange(0, 1000, 100)                     # 10 Hz log rows
    changed = np.zeros(10, bool)
    changed[[0, 3]] = True                          # fusions visible as value changes
    fixes = np.array([5, 205, 405, 605, 805])       # 5 Hz fixes
    out = credit_fixes(t, changed, fixes)
    # fix 0 -> row 1 (rows 1-2 unchanged), fix 205 -> row 3 already changed, then rows 5, 7, 9
    assert np.flatnonzero(out).tolist() == [0, 1, 3, 5, 7, 9]
    assert credit_fixes(t, changed, None) is changed


@pytest.mark.parametrize("name", ["masterthesis-target-system__baseline_20260406_010254__00000001.BIN",
                                  "ardupilot-log-diagnosis__log_0036_mechanical_failure.bin"])
def test_imu_acceleration_in_ned_matches_the_ekf_velocity(name):
    """IMU specific force rotated with ATT plus gravity is the vehicle's NED acceleration."""
    log = load(real_log_path(name))
    m = log.motion
    assert m.acceleration_ned is not None and m.acceleration_ned.shape == m.velocity_ned.shape
    dv = np.gradient(m.velocity_ned, m.time_us * 1e-6, axis=0)
    ok = np.isfinite(m.acceleration_ned).all(axis=1)
    for axis in range(3):
        assert np.corrcoef(m.acceleration_ned[ok, axis], dv[ok, axis])[0, 1] > 0.95
    assert np.all(np.abs(np.nanmean(m.acceleration_ned, axis=0)) < 0.2)  # gravity removed


def _fmt(type_id: int, length: int, name: bytes, fmt: bytes, cols: bytes) -> bytes:
    return (b"\xa3\x95\x80" + bytes([type_id, length]) + name.ljust(4, b"\0") + fmt.ljust(16, b"\0")
            + cols.ljust(64, b"\0"))


def _hand_built_log():
    """FMT of FMT, FMT of a 12-byte 'TST' (TimeUS, B), then TST records at known offsets."""
    head = _fmt(0x80, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns") + \
        _fmt(0x81, 12, b"TST", b"QB", b"TimeUS,V")
    recs = [b"\xa3\x95\x81" + (1000 * (i + 1)).to_bytes(8, "little") + bytes([i]) for i in range(50)]
    return head, recs


def test_pymavlink_build_offsets_on_a_hand_built_buffer():
    """pymavlink.dfindexer.build_offsets (not public API, pinned in pyproject.toml): the offsets of
    every record by type, for a buffer whose layout is known by construction."""
    from pymavlink.dfindexer import build_offsets
    head, recs = _hand_built_log()
    buf = head + b"".join(recs)
    offs = build_offsets(memoryview(bytearray(buf)), 0x80, 89, 3, 4, 0xA3, 0x95)
    assert list(offs[0x80]) == [0, 89]
    assert list(offs[0x81]) == [178 + 12 * i for i in range(50)]
    assert sum(len(x) for x in offs) == 52


def test_garbage_stretches_are_cut_out_before_indexing():
    """index_records gives build_offsets' offsets, mapped back, with long garbage cut out: the
    records after 30 kB of zeros and of random bytes without a header pair are where they were put."""
    from pymavlink.dfindexer import build_offsets
    from parsers.dataflash.records import index_records
    head, recs = _hand_built_log()
    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, 30000, dtype=np.uint8).tobytes().replace(b"\xa3", b"\x00")
    parts = [head] + recs[:20] + [bytes(30000)] + recs[20:35] + [noise] + recs[35:]
    buf = b"".join(parts)
    expected, pos = [], len(head)
    for p in parts[1:]:
        if p.startswith(b"\xa3\x95\x81") and len(p) == 12:
            expected.append(pos)
        pos += len(p)
    offs = index_records(build_offsets, buf, len(buf), len(head))
    assert list(offs[0x81]) == expected and len(expected) == 50


def test_dataflash_head_then_random_bytes_is_bounded(tmp_path):
    """A DataFlash head followed by 3 MB of random bytes: read (the indexer's per-byte 'bad header'
    lines are no longer kept: ~340 bytes of memory per input byte), the garbage reported once with
    the offset of its first byte (benchmarks/fuzz.py measures the time and memory)."""
    src = real_log_path(SRC).read_bytes()
    df = DataFlash(str(real_log_path(SRC)))
    head_end = int(df.offsets("XKF1")[0])            # everything before the first EKF record
    df.close()
    rng = np.random.default_rng(11)
    p = tmp_path / "head_then_garbage.bin"
    p.write_bytes(src[:head_end] + rng.integers(0, 256, 3_000_000, dtype=np.uint8).tobytes())
    log = open_log(p)
    gap = [w for w in log.warnings if "not part of any complete record" in w]
    assert gap and f"the first at byte {head_end}" in gap[0], log.warnings
    assert log.streams == []


def test_imu_reference_is_corrected_with_the_filter_accelerometer_bias(tmp_path):
    """The IMU acceleration reference (motion.acceleration_ned) subtracts core 0's XKF2 bias estimate:
    a simulated flight with a large turn-on accelerometer bias (0.3 m/s^2 per axis drawn) leaves a
    body-frame mean error near 0 instead of the bias itself (which, turning with the heading, would
    read as an antenna offset)."""
    from scipy.spatial.transform import Rotation

    from auditor.sim import write_log
    from auditor.sim.ekf import FilterConfig
    from auditor.sim.run import SimResult, make_sensors, make_trajectory, resolve_knobs, run_filter
    from auditor.sim.truth import BOOT_US, SensorModel

    seed = 5
    traj = make_trajectory(120.0, np.random.default_rng([seed, 1]))
    sens = make_sensors(traj, SensorModel(accel_bias_sigma=0.3), np.random.default_rng([seed, 2]))
    res = SimResult("healthy", resolve_knobs("healthy", {}), seed, 120.0, traj, sens,
                    run_filter(traj, sens, FilterConfig.for_autopilot("ardupilot")))
    path = tmp_path / "bias.bin"
    write_log(res, str(path), "dataflash", "10hz", truth_json=False)
    mo = open_log(str(path)).motion
    assert "XKF2.AX..AZ" in mo.source
    assert np.linalg.norm(sens.accel_bias) > 0.3            # the error the correction removes
    t = mo.time_us * 1e-6 - BOOT_US * 1e-6
    a_true = np.gradient(traj.vel, traj.t, axis=0)
    err = mo.acceleration_ned - np.column_stack([np.interp(t, traj.t, a_true[:, j]) for j in range(3)])
    eul = np.column_stack([np.interp(t, traj.t, np.unwrap(traj.euler[:, j])) for j in (2, 1, 0)])
    body = np.einsum("nji,nj->ni", Rotation.from_euler("ZYX", eul).as_matrix(), err)
    air = (t > traj.takeoff_s + 5) & (t < traj.land_s)
    assert np.all(np.abs(np.nanmean(body[air], axis=0)) < 0.03)
