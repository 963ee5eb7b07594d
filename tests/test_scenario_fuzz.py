"""Every Scenario field, and every field of its option tables, given hostile values:
each case either builds an env that resets and steps (quickly, with finite
observations inside their space), or raises ValueError/TypeError naming the field."""

from __future__ import annotations

import dataclasses
import math
import time
import tracemalloc
from typing import Any

import numpy as np
import pytest
from helpers import run_steps
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sync_env
from sync_env import make_scenario

HOSTILE: list[Any] = [
    None, True, False, "x", "", math.nan, math.inf, -math.inf, 0, 0.0, -1, -1.5, 1e-300, 1e300,
    10**30, [], {}, (), complex(1, 1), np.array([math.nan]), [1.0, 2.0, 3.0], (0.5,), 3, 1e-3,
]  # fmt: skip

BASE = make_scenario("rl")
sync_env.parallel_env(BASE).reset(seed=0)  # compile the kernels before anything is timed
TOP_FIELDS = [f.name for f in dataclasses.fields(BASE) if f.name not in ("model",)]
NESTED = {
    f.name: [g.name for g in dataclasses.fields(getattr(BASE, f.name))]
    for f in dataclasses.fields(BASE)
    if dataclasses.is_dataclass(getattr(BASE, f.name)) and not isinstance(getattr(BASE, f.name), type)
}


@st.composite
def override(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    field = draw(st.sampled_from(TOP_FIELDS))
    value = draw(st.sampled_from(HOSTILE))
    if field in NESTED and NESTED[field] and draw(st.booleans()):
        sub = draw(st.sampled_from(NESTED[field]))
        return sub, {field: {sub: value}}
    return field, {field: value}


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=override())
def test_hostile_scenario_values_build_a_working_env_or_raise_naming_the_field(
    case: tuple[str, dict[str, Any]],
) -> None:
    name, overrides = case
    start = time.perf_counter()
    tracemalloc.start()  # numpy's allocations are traced too
    try:
        sc = make_scenario("rl", **overrides)
        env = sync_env.parallel_env(sc)
    except (ValueError, TypeError) as exc:
        assert name in str(exc) or name.replace("_", " ") in str(exc), (overrides, str(exc))
        return
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 1 << 30, (overrides, peak)  # building the env took less than 1 GiB
    obs, _ = env.reset(seed=0)
    obs, *_ = run_steps(env, 3)  # ends early if the episode does
    for agent, o in obs.items():
        assert np.all(np.isfinite(o)) and env.observation_space(agent).contains(o), (overrides, agent)
    assert time.perf_counter() - start < 2.0, overrides
