"""The same campaign gives bit-identical per-run results on the local process pool and on a Dask
LocalCluster, with 1 or 2 workers, and each run is reproduced by run_scenario from its seed and values
alone (issue 9).  Real flights (hover-steps with turbulence, so the seed matters): in CI the 2-run campaign
on the local pool and on a Dask LocalCluster, each with 1 and 2 workers, plus a direct in-process run; the
slow test is the same matrix on 4 runs."""

from __future__ import annotations

import json

import pytest

from sitl.campaign import load_campaign, run_campaign
from sitl.campaign.worker import flat_metrics
from sitl.jsonsafe import json_safe
from sitl.scenarios.run import run_scenario

SMALL = """\
scenario = "hover-steps"
runs = {runs}
seed = 11
[set]
turbulence_intensity = 0.5
[dispersions]
air_density = {{ dist = "uniform", low = 0.0145, high = 0.0185 }}
inertia_xx = {{ dist = "truncnormal", mean = 0.0, std = 0.1, low = -0.2, high = 0.2, relative = true }}
inertia_yy = {{ same_as = "inertia_xx" }}
mass = {{ dist = "choice", values = [1.75, 1.85] }}
"""


def _fly(tmp_path, runs, workers, scheduler, tag):
    path = tmp_path / f"c{runs}.toml"
    path.write_text(SMALL.format(runs=runs))
    camp = load_campaign(path)
    res = run_campaign(camp, tmp_path / f"out-{tag}", workers=workers, scheduler=scheduler, progress=False,
                       plots=tag == "local2")
    assert res["failures"] == 0 and res["resumed"] == 0
    return camp, res


def _same(a, b):
    # compare as written (JSON): every metric bit for bit (json floats are repr, exact)
    assert json.dumps(json_safe(a["runs"])) == json.dumps(json_safe(b["runs"]))


ENGINES = ((1, None, "local1"), (2, None, "local2"), (1, "local", "dask1"), (2, "local", "dask2"))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The 2-run campaign on each engine: local pool and Dask LocalCluster, 1 and 2 workers."""
    d = tmp_path_factory.mktemp("engines")
    return d, {tag: _fly(d, 2, workers, scheduler, tag) for workers, scheduler, tag in ENGINES}


@pytest.mark.parametrize("tag", [t for _, _, t in ENGINES[1:]])
def test_every_engine_and_worker_count_gives_bit_identical_runs(flown, tag):
    _, res = flown
    _same(res["local1"][1], res[tag][1])


def test_runs_are_reproducible_from_seed_and_values_alone(flown):
    d, res = flown
    local = res["local2"][1]
    r0 = local["runs"][0]
    assert local["runs"][0]["metrics"] != local["runs"][1]["metrics"]  # the dispersions do change the flight
    # run 0 again, in this process, from its seed and its values alone
    direct = run_scenario("hover-steps", "nonlinear", "ingenuity", r0["seed"],
                          sets=["turbulence_intensity=0.5", *(f"{k}={v!r}" for k, v in r0["values"].items())])
    assert json_safe(flat_metrics(direct)) == json_safe(r0["metrics"])
    # and the turbulence really depends on the seed: another seed, the same values, another flight
    other = run_scenario("hover-steps", "nonlinear", "ingenuity", r0["seed"] + 1,
                         sets=["turbulence_intensity=0.5", *(f"{k}={v!r}" for k, v in r0["values"].items())])
    assert flat_metrics(other)["rms_error_m"] != r0["metrics"]["rms_error_m"]
    out = d / "out-local2"
    for name in ("results.csv", "summary.json", "trajectories.png", "hist_settling_time_s_n.png",
                 "scatter_overshoot_pct_n.png"):
        assert (out / name).exists(), name


@pytest.mark.slow
def test_full_engine_matrix_is_bit_identical_on_more_runs(tmp_path):
    _, ref = _fly(tmp_path, 4, 1, None, "local1")
    for workers, scheduler, tag in ENGINES[1:]:
        _, res = _fly(tmp_path, 4, workers, scheduler, tag)
        _same(ref, res)
