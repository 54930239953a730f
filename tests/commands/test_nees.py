"""ekf-audit nees: Monte-Carlo NEES across runs with ground truth."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from conftest import REPO


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "auditor", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=120)


def test_monte_carlo_nees_band_fraction():
    from auditor.commands.nees import monte_carlo_nees

    rng = np.random.default_rng(13)
    good = [{"velocity": (np.arange(0, 200, 0.5), rng.chisquare(3, 400), 3)} for _ in range(25)]
    r = monte_carlo_nees(good, step=0.5)["velocity"]
    assert r["runs"] == 25 and r["fraction_inside"] > 0.9
    bad = [{"velocity": (np.arange(0, 200, 0.5), 3 * rng.chisquare(3, 400), 3)} for _ in range(25)]
    assert monte_carlo_nees(bad, step=0.5)["velocity"]["fraction_inside"] < 0.05


def test_nees_cli_bad_input(tmp_path):
    p = _cli("nees", str(tmp_path / "missing.ulg"))
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a log at all")
    p = _cli("nees", str(junk))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


def test_nees_summary_healthy_and_cli(audited):
    from auditor.engine import nees_summary

    _, _, log = audited("healthy", seed=21)
    s = nees_summary(log)
    assert s and set(s["groups"]) == {"position", "velocity"}
    assert all(g["verdict"] == "consistent" for g in s["groups"].values())
    paths = [audited("healthy", seed=seed)[2].path for seed in (21, 22)]      # two runs of one scenario
    p = _cli("nees", *paths)
    assert p.returncode == 0, p.stderr
    assert "position" in p.stdout and "velocity" in p.stdout and "%" in p.stdout
