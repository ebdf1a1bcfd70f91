"""The benchmark scripts run and print their figure in the agreed form (the figure itself is not a test)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_plant_bench_prints_rtf():
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "plant.py"), "--seconds", "2"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    last = p.stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"plant_rtf (\d+(\.\d+)?)", last)
    assert m and float(m.group(1)) > 0
    # the vehicle stayed in hover during the benchmark (the figure is for flight, not a crash on the ground)
    assert "final altitude 19." in p.stdout or "final altitude 20." in p.stdout


def test_realtime_bench_refuses_bad_arguments_in_one_line():
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "realtime.py"), "--repeat", "0"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 2 and p.stderr.startswith("error: ") and len(p.stderr.strip().splitlines()) == 1


def test_figure_note_carries_load_and_reference_ratio():
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import realtime
    finally:
        sys.path.remove(str(ROOT / "bench"))
    s = realtime.note(30.0, 150.0, 0.5)
    assert s == f"(load 0.5 on {realtime.NCPU} cores; reference plant_rtf 150.0, ratio 0.2000)"


@pytest.mark.slow
def test_realtime_bench_prints_every_figure_with_load_and_reference():
    """A short run of the whole benchmark (2 s flights, the default mission through mars-gcs fly): every
    figure printed, the last two lines inprocess_rtf and lockstep_rtf, each figure line with its load and
    reference ratio; the two shells flew the same flight (no warning)."""
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "realtime.py"), "--duration", "2"], capture_output=True,
                       text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "warning" not in p.stderr, p.stderr
    lines = p.stdout.strip().splitlines()
    num = r"(\d+(\.\d+)?)"
    note = rf"\(load {num} on \d+ cores; reference plant_rtf {num}, ratio {num}\)"
    assert re.fullmatch(rf"inprocess_rtf {num} {note}", lines[-2]), lines[-2]
    assert re.fullmatch(rf"lockstep_rtf {num} {note}", lines[-1]), lines[-1]
    figures = {ln.split()[0]: ln.split()[1] for ln in lines if re.match(r"[a-z_]+ \d", ln)}
    for key in ("reference_plant_rtf", "mission_rtf", "warm_start_s", "inprocess_us_per_tick",
                "lockstep_sitl_us_per_tick", "lockstep_autopilot_us_per_tick", "inprocess_cpu_rtf", "lockstep_cpu_rtf"):
        assert key in figures and float(figures[key]) > 0, (key, p.stdout)
    mission = next(ln for ln in lines if ln.startswith("mission   run"))
    assert "ok True" in mission, mission
    # the default mission's vehicle time includes the flight (arm to landing) and its start-up on the pad
    sim, flight = (float(x) for x in re.search(r"sim ([\d.]+) s \(flight ([\d.]+) s\)", mission).groups())
    assert sim >= flight > 30.0


@pytest.mark.slow
def test_campaign_bench_prints_cpu_per_run_on_truth_and_filter():
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "campaign.py"), "--cpu-only", "--cpu-runs", "1"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    got = {ln.split()[1]: float(ln.split()[2]) for ln in p.stdout.splitlines()
           if ln.startswith("campaign_cpu_s_per_run ")}
    assert set(got) == {"truth", "ekf"} and 0 < got["truth"] < got["ekf"], p.stdout   # the filter costs more
    assert "0 failed" in p.stdout
