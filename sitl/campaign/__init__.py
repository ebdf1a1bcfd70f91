"""Monte Carlo campaigns: a TOML file of dispersions over the Mars environment, the vehicle (and, once they
are parameters, its sensors), flown as hundreds of seeded scenario runs on a local process pool or a Dask
cluster, with a per-run table, a summary and plots.

    from sitl.campaign import load_campaign, run_campaign
    res = run_campaign(load_campaign("campaigns/complex-gust-robustness.toml"), "out/cg", workers=2)

CLI: ``python -m sitl.campaign FILE [--workers N] [--scheduler local|ADDRESS] [--out DIR] [--json]`` (also
``mars-sitl campaign ...``).  The file format and the seeding rules: :mod:`sitl.campaign.spec`; how runs are
submitted, retried, isolated and stopped: :mod:`sitl.campaign.execute`; the code fingerprint every record
carries: :mod:`sitl.campaign.fingerprint`; stand-in jobs for tests and benchmarks: :mod:`sitl.campaign.standin`.
"""

from .execute import Engine, default_workers
from .run import run_campaign
from .spec import Campaign, CampaignError, Dispersion, load_campaign, parse_campaign, run_seed

__all__ = ["Campaign", "CampaignError", "Dispersion", "Engine", "default_workers", "load_campaign",
           "parse_campaign", "run_campaign", "run_seed"]
