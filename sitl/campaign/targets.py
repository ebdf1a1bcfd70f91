"""Headline metrics of each scenario and the thesis's targets for them (the figures tests/test_scenarios.py
asserts for the nominal vehicle).  A target is an upper limit on the metric."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    metric: str      # flattened metric name (see worker.flat_metrics)
    limit: float     # upper limit, in the metric's units
    units: str
    source: str


_STEP_AXES = ("n", "e", "d", "yaw")

HEADLINE: dict[str, tuple[Target, ...]] = {
    "complex-gust": (
        Target("rms_error_m", 0.15, "m", "thesis: rms tracking error of the complex trajectory <= 0.15 m"),
        Target("max_error_gust_m", 0.5, "m", "thesis: largest error in the 10 m/s gust <= 0.5 m"),
        Target("final_error_m", 0.1, "m", "thesis: lands within 0.1 m of the target"),
    ),
    "hover-steps": (
        *(Target(f"settling_time_s.{a}", 8.0, "s", "thesis: 2 % settling <= 8 s") for a in _STEP_AXES),
        *(Target(f"overshoot_pct.{a}", 15.0, "%", "thesis: overshoot <= 15 %") for a in _STEP_AXES),
    ),
    "large-steps": (
        *(Target(f"overshoot_pct.{a}", 10.0, "%", "thesis: nonlinear controller overshoot <= 10 %")
          for a in ("n", "e", "d")),
        *(Target(f"settling_time_s.{a}", 8.0, "s", "thesis: 2 % settling <= 8 s") for a in ("n", "e", "d")),
    ),
}


def headline(scenario: str) -> tuple[Target, ...]:
    return HEADLINE.get(scenario, (Target("rms_error_m", float("inf"), "m", "no target"),))
